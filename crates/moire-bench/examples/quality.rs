//! Prints the coverage, wrong-pose and σ-calibration section of a finished or running bench or
//! range run from its rows alone (nothing is rendered, nothing in the run's folder is written).
//!
//! `quality RESULTS_CSV [SVG_OUT]`: the section of `report.md` / `ranges.md` for the rows of
//! `RESULTS_CSV` on stdout; with `SVG_OUT`, the calibration plot written there.
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (csv, svg) = match &args[..] {
        [csv] => (csv, None),
        [csv, svg] => (csv, Some(svg)),
        _ => return Err("usage: quality RESULTS_CSV [SVG_OUT]".into()),
    };
    let text = std::fs::read_to_string(csv).map_err(|e| format!("{csv}: {e}"))?;
    let recs = moire_bench::report::parse(&text);
    let name = svg.map_or("calibration.svg", |s| s.as_str());
    print!("{}", moire_bench::report::quality::section(&recs, name));
    if let Some(path) = svg {
        std::fs::write(path, moire_bench::report::quality::calibration_svg(&recs))
            .map_err(|e| format!("{path}: {e}"))?;
    }
    Ok(())
}
