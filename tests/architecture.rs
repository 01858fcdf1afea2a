//! Architecture invariants that the compiler cannot see, checked on the source tree:
//! the domain core `src/space` knows nothing of tokio, tonic, prost or the file system.

use std::{fs, path::Path};

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in fs::read_dir(dir).expect("readable source dir") {
        let path = entry.expect("dir entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn space_knows_nothing_of_transport_runtime_or_disk() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/space");
    let mut files = Vec::new();
    rust_files(&root, &mut files);
    assert!(files.len() >= 5, "src/space should hold the core's modules");
    let forbidden =
        ["tokio", "tonic", "prost", "std::fs", "std::net", "crate::proto", "crate::grpc"];
    let mut hits = Vec::new();
    for file in &files {
        let text = fs::read_to_string(file).expect("readable source");
        for (i, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            for word in forbidden {
                if code.contains(word) {
                    hits.push(format!("{}:{}: {}", file.display(), i + 1, line.trim()));
                }
            }
        }
    }
    assert!(hits.is_empty(), "src/space must stay pure:\n{}", hits.join("\n"));
}
