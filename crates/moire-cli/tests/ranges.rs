//! `moire ranges` with external estimators: the `moire estimate` command run through the
//! external protocol reproduces the built-in `paper` estimator photo for photo and edge for
//! edge; a program that hangs or crashes gives rows with the reason, not a failed run; bad
//! options are one-line errors.

use std::path::PathBuf;
use std::process::Command;

fn moire() -> Command {
    Command::new(env!("CARGO_BIN_EXE_moire"))
}

fn fresh_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("moire-ranges-cli-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// CSV fields (quoted fields may hold commas).
fn fields(l: &str) -> Vec<String> {
    let mut out = Vec::new();
    let (mut cur, mut q) = (String::new(), false);
    for c in l.chars() {
        match c {
            '"' => q = !q,
            ',' if !q => out.push(std::mem::take(&mut cur)),
            _ => cur.push(c),
        }
    }
    out.push(cur);
    out
}

#[test]
fn an_external_estimator_is_searched_and_scored_like_a_built_in_one() {
    let out = fresh_dir("external");
    let exe = env!("CARGO_BIN_EXE_moire");
    let o = moire()
        .args(["ranges", "--out"])
        .arg(&out)
        .args([
            "--pairs",
            "S1:C1",
            "--estimators",
            "paper",
            "--poses",
            "1",
            "--resolution-pct",
            "20",
            "--edge-tol-pct",
            "10",
            "--quiet",
            "--external",
        ])
        .arg(format!(
            "cli={exe} estimate {{photo}} --camera {{camera}} --screen {{screen}} --mode paper --json"
        ))
        .args(["--external", "crash=sh -c 'echo boom >&2; exit 3'"])
        .output()
        .expect("run moire");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let results = std::fs::read_to_string(out.join("results.csv")).expect("results.csv");
    let mut lines = results.lines();
    let head = fields(lines.next().expect("header"));
    let col = |n: &str| head.iter().position(|h| h == n).expect(n);
    let (job, est, status, error, dist) = (
        col("job"),
        col("estimator"),
        col("status"),
        col("error"),
        col("est_distance_mm"),
    );
    let rows: Vec<Vec<String>> = lines.map(fields).collect();
    let mut photos = 0;
    for paper in rows.iter().filter(|r| r[est] == "paper") {
        let of = |name: &str| {
            rows.iter()
                .find(|r| r[job] == paper[job] && r[est] == name)
                .unwrap_or_else(|| panic!("job {}: no {name} row", paper[job]))
        };
        let cli = of("cli");
        assert_eq!(
            (&cli[status], &cli[dist]),
            (&paper[status], &paper[dist]),
            "job {}",
            paper[job]
        );
        let crash = of("crash");
        assert_eq!(crash[status], "failed");
        assert!(crash[error].contains("crashed") && crash[error].contains("boom"));
        photos += 1;
    }
    assert!(photos >= 6, "{photos} photos");
    // Same photos, same answers: the same edges after the same probes.
    let ranges = std::fs::read_to_string(out.join("ranges.csv")).expect("ranges.csv");
    let edges = |name: &str| -> Vec<Vec<String>> {
        ranges
            .lines()
            .map(fields)
            .filter(|r| r[3] == name)
            .map(|r| r[4..11].to_vec())
            .collect()
    };
    assert_eq!(edges("cli"), edges("paper"));
    assert_eq!(edges("paper").len(), 2);
    assert!(
        edges("crash")
            .iter()
            .all(|r| r[0].is_empty() && r[4] == "none")
    );
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_hanging_external_is_a_timeout_row_and_bad_options_are_one_line_errors() {
    let out = fresh_dir("timeout");
    let o = moire()
        .args(["ranges", "--out"])
        .arg(&out)
        .args([
            "--pairs",
            "S1:C1",
            "--estimators",
            "",
            "--poses",
            "1",
            "--resolution-pct",
            "10",
            "--edge-tol-pct",
            "20",
            "--quiet",
            "--external",
            "hang=sleep 30",
            "--external-timeout-s",
            "0.5",
        ])
        .output()
        .expect("run moire");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let results = std::fs::read_to_string(out.join("results.csv")).expect("results.csv");
    let rows: Vec<&str> = results.lines().skip(1).collect();
    // Nothing passes, so each side stops after its seven starting probes.
    assert_eq!(rows.len(), 14, "{results}");
    assert!(
        rows.iter()
            .all(|r| r.contains("timeout: killed after 0.5 s"))
    );
    let _ = std::fs::remove_dir_all(&out);

    for (args, want) in [
        (vec!["--criterion", "pose:1"], "criterion"),
        (vec!["--pairs", "S1:C9"], "C9"),
        (vec!["--estimators", "aruco-pnp"], "aruco-pnp"),
        (vec!["--external", "full=true"], "built-in"),
        (vec!["--external", "x=a 'b"], "quote"),
        (vec!["--poses", "0"], "poses"),
        (vec!["--resolution-pct", "5"], "resolution_pct"),
    ] {
        let out = fresh_dir("bad");
        let o = moire()
            .args(["ranges", "--out"])
            .arg(&out)
            .args(&args)
            .output()
            .expect("run moire");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?}: succeeded");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!out.join("results.csv").exists(), "{args:?}: wrote results");
    }
}
