//! The range finder end to end on two pairs at a small sensor crop: the edges fall on their
//! side of the critical distance and meet the analytic band, every edge is audited by the
//! probes in `results.csv`, a killed run resumes to the same bytes, and two shards merge into
//! the bytes of the unsharded run.

use std::path::{Path, PathBuf};

use moire_bench::ranges::{Criterion, EdgeStatus, RangeConfig, RangeSpec, merge, run};
use moire_bench::report::parse;

/// The files a range run writes besides `results.csv` (whose timing columns vary).
const OUTPUTS: [&str; 5] = [
    "ranges.csv",
    "ranges.md",
    "ranges.svg",
    "ranges_calibration.svg",
    "ranges.json",
];

fn spec() -> RangeSpec {
    RangeSpec {
        estimators: vec!["full".into()],
        poses: 1,
        resolution_pct: 20.0,
        edge_tolerance: 0.1,
        ..RangeSpec::new(vec![("S1".into(), "C1".into()), ("S4".into(), "C7".into())])
    }
}

fn config(shard: Option<(usize, usize)>) -> RangeConfig {
    RangeConfig {
        spec: spec(),
        shard,
        jobs: 2,
        gpu: true,
        progress: false,
        render: true,
    }
}

fn fresh(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("moire-ranges-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn read(dir: &Path, f: &str) -> Vec<u8> {
    std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{}: {e}", dir.join(f).display()))
}

/// `results.csv` without the timing columns (wall times differ from run to run).
fn untimed(dir: &Path) -> Vec<Vec<String>> {
    let text = String::from_utf8(read(dir, "results.csv")).expect("utf-8");
    let head: Vec<&str> = text.lines().next().expect("header").split(',').collect();
    let skip = [
        head.iter().position(|c| *c == "time_ms").expect("time_ms"),
        head.iter()
            .position(|c| *c == "render_s")
            .expect("render_s"),
    ];
    text.lines()
        .map(|l| {
            // Fields split on commas outside quotes.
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
            out.into_iter()
                .enumerate()
                .filter(|(i, _)| !skip.contains(i))
                .map(|(_, v)| v)
                .collect()
        })
        .collect()
}

#[test]
fn ranges_bracket_their_side_resume_and_merge_to_the_unsharded_bytes() {
    let one = fresh("one");
    let o = run(&config(None), &one).expect("run");
    assert_eq!(o.results.len(), 4, "2 pairs × 2 sides × 1 estimator");
    assert_eq!(o.rendered, o.photos);
    let crit = Criterion::parse(&spec().criterion).expect("criterion");
    let recs = parse(&String::from_utf8(read(&one, "results.csv")).expect("utf-8"));
    for r in &o.results {
        let what = format!("{}:{} {}", r.screen, r.camera, r.side);
        let (Some(n), Some(f)) = (r.near, r.far) else {
            panic!("{what}: no range found ({r:?})");
        };
        // Physics: the range lies on its side of the critical distance, where the moiré is
        // slow, and overlaps the paper's analytic band on that side.
        let dc = r.critical_distance_mm;
        if r.side == "near" {
            assert!(
                f.distance_mm < dc,
                "{what}: far edge {} ≥ d_c {dc}",
                f.distance_mm
            );
        } else {
            assert!(
                n.distance_mm > dc,
                "{what}: near edge {} ≤ d_c {dc}",
                n.distance_mm
            );
        }
        assert!(n.distance_mm < f.distance_mm, "{what}: {n:?} {f:?}");
        assert!(
            n.distance_mm < r.direct_band_mm.1 && f.distance_mm > r.direct_band_mm.0,
            "{what}: {}–{} misses the direct band {:?}",
            n.distance_mm,
            f.distance_mm,
            r.direct_band_mm
        );
        // Audit: the edge probe passes in results.csv; a bracketed edge has a failing probe
        // beyond it, within the tolerance.
        let at = |d: f64| -> Vec<_> {
            recs.iter()
                .filter(|x| {
                    x.screen == r.screen && x.camera == r.camera && (x.distance_mm - d).abs() < 1e-3
                })
                .collect()
        };
        for (e, outward) in [(n, -1.0), (f, 1.0)] {
            let here = at(e.distance_mm);
            assert!(
                !here.is_empty() && here.iter().all(|x| crit.passes(x)),
                "{what}: {e:?}"
            );
            if e.status == EdgeStatus::Bracketed {
                assert!(
                    e.uncertainty_mm <= 0.1 * e.distance_mm + 1e-9,
                    "{what}: {e:?}"
                );
                let beyond = at(e.distance_mm + outward * e.uncertainty_mm);
                assert!(
                    !beyond.is_empty() && !beyond.iter().all(|x| crit.passes(x)),
                    "{what}: nothing fails beyond {e:?}"
                );
            }
        }
        assert!((3..=30).contains(&r.probes), "{what}: {} probes", r.probes);
    }
    // The coverage and calibration section after the edges, one row per camera of the run,
    // with a plot beside it.
    let md = String::from_utf8(read(&one, "ranges.md")).expect("utf-8");
    let at = md
        .find("## Coverage, wrong poses and σ calibration")
        .expect("section");
    assert!(at > md.find("## Edges").expect("edges"));
    for r in &o.results {
        let row = format!("| {} | {} |", r.estimator, r.camera);
        assert!(md[at..].contains(&row), "{row} in {md}");
    }
    assert!(md.contains("](ranges_calibration.svg)"));
    assert!(read(&one, "ranges_calibration.svg").ends_with(b"</svg>\n"));

    // Killed mid-run: keep the first half of the rows and a torn line; the rerun renders only
    // the rest and writes the same reports.
    let again = fresh("resume");
    std::fs::create_dir_all(&again).expect("dir");
    let text = String::from_utf8(read(&one, "results.csv")).expect("utf-8");
    let lines: Vec<&str> = text.lines().collect();
    let keep = 1 + (lines.len() - 1) / 2;
    let mut cut = lines[..keep].join("\n");
    cut.push('\n');
    cut.push_str(&lines[keep][..lines[keep].len() / 2]);
    std::fs::write(again.join("results.csv"), cut).expect("write");
    let o2 = run(&config(None), &again).expect("resume");
    assert_eq!(o2.resumed, keep - 1);
    assert_eq!(o2.rendered, o.photos - (keep - 1));
    for f in OUTPUTS {
        assert!(read(&one, f) == read(&again, f), "{f} differs after resume");
    }
    assert_eq!(untimed(&one), untimed(&again));

    // Two shards merged equal the unsharded run.
    let (s0, s1, merged) = (fresh("s0"), fresh("s1"), fresh("merged"));
    run(&config(Some((0, 2))), &s0).expect("shard 0");
    run(&config(Some((1, 2))), &s1).expect("shard 1");
    assert!(
        merge(&merged, std::slice::from_ref(&s0)).is_err(),
        "one shard of two"
    );
    merge(&merged, &[s1.clone(), s0.clone()]).expect("merge");
    for f in OUTPUTS {
        assert!(read(&one, f) == read(&merged, f), "{f} differs after merge");
    }
    assert_eq!(untimed(&one), untimed(&merged));
    // Another spec in the same folder is refused.
    let mut other = config(None);
    other.spec.poses = 2;
    assert!(run(&other, &one).is_err());
    for d in [one, again, s0, s1, merged] {
        let _ = std::fs::remove_dir_all(d);
    }
}
