//! Parses and validates every `shaders/*.wgsl` of the workspace with naga; a shader error fails
//! the build with naga's diagnostic.

use std::path::Path;

fn main() {
    // Read at run time: a build script binary may be reused from another checkout of the
    // workspace, whose compile-time path would be stale.
    let manifest = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into());
    let dir = Path::new(&manifest).join("../../shaders");
    println!("cargo:rerun-if-changed={}", dir.display());
    let mut entries: Vec<_> = match std::fs::read_dir(&dir) {
        Ok(rd) => rd
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "wgsl"))
            .collect(),
        Err(e) => panic!("cannot read {}: {e}", dir.display()),
    };
    entries.sort();
    let mut failed = Vec::new();
    for path in entries {
        println!("cargo:rerun-if-changed={}", path.display());
        let name = path.display().to_string();
        let src =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("cannot read {name}: {e}"));
        let module = match naga::front::wgsl::parse_str(&src) {
            Ok(m) => m,
            Err(e) => {
                failed.push(e.emit_to_string_with_path(&src, &name));
                continue;
            }
        };
        let mut v = naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        );
        if let Err(e) = v.validate(&module) {
            failed.push(e.emit_to_string_with_path(&src, &name));
        }
    }
    if !failed.is_empty() {
        for f in &failed {
            for line in f.lines() {
                println!("cargo:warning={line}");
            }
        }
        panic!("WGSL validation failed:\n{}", failed.join("\n"));
    }
}
