"""The example script of docs/python.md runs and reports a small error."""

import re
import subprocess
import sys

from conftest import ROOT


def test_docs_example_runs():
    text = (ROOT / "docs" / "python.md").read_text()
    script = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, check=True)
    m = re.search(r"error ([+-]\d+\.\d+) mm", out.stdout)
    assert m, out.stdout
    assert abs(float(m.group(1))) < 1.0
