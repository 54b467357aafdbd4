//! The `moire dataset` arguments as the binary wires them (an enum variant holding
//! `DatasetArgs`): run, --shard, merge and verify through `cli::run`.

#![allow(clippy::unwrap_used)]

use clap::{Parser, Subcommand};
use moire_dataset::cli::DatasetArgs;

#[derive(Parser)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    Dataset(DatasetArgs),
}

fn parse(args: &[&str]) -> Result<DatasetArgs, clap::Error> {
    let mut v = vec!["moire", "dataset"];
    v.extend_from_slice(args);
    Cli::try_parse_from(v).map(|c| match c.command {
        Command::Dataset(a) => a,
    })
}

#[test]
fn cli_run_shard_merge_verify() {
    let guard = tempfile::Builder::new()
        .prefix("moire-ds-cli-")
        .tempdir()
        .unwrap();
    let d = guard.path();
    let spec = d.join("spec.toml");
    std::fs::write(
        &spec,
        "count = 4\nseed = 3\n[devices]\nscreens = [\"S2\"]\ncameras = [\"C1\"]\n[pose]\ndistance_mm = [300, 350]\n[render]\nwindow_center_px = [16, 16]\n",
    )
    .unwrap();
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    for k in 0..2 {
        let out = s(&d.join(format!("s{k}")));
        let shard = format!("{k}/2");
        let a = parse(&[
            &s(&spec),
            "--out",
            &out,
            "--shard",
            &shard,
            "--backend",
            "cpu",
            "--quiet",
        ])
        .unwrap();
        moire_dataset::cli::run(a).unwrap();
    }
    let m = s(&d.join("merged"));
    let a = parse(&["merge", &m, &s(&d.join("s0")), &s(&d.join("s1"))]).unwrap();
    moire_dataset::cli::run(a).unwrap();
    moire_dataset::cli::run(parse(&["verify", &m]).unwrap()).unwrap();
    std::fs::remove_file(d.join("merged/train/rgb/000002.png")).unwrap();
    let e = moire_dataset::cli::run(parse(&["verify", &m]).unwrap())
        .unwrap_err()
        .to_string();
    assert!(e.contains("1 problem"), "{e}");
    // Argument errors.
    assert!(parse(&[&s(&spec)]).is_err(), "--out is required");
    assert!(parse(&[&s(&spec), "--out", "x", "--shard", "2/2"]).is_err());
    assert!(parse(&[&s(&spec), "--out", "x", "--shard", "1"]).is_err());
    assert!(
        parse(&["merge", "out"]).is_err(),
        "merge needs shard folders"
    );
}
