//! Every relative link in the project's Markdown resolves: the README, the
//! docs, the results' READMEs and reports, and the crates' own documents.

use std::path::{Path, PathBuf};
use swarmpilot_e2e::workspace_root;

/// The Markdown files whose links are checked: `results/` at every depth
/// (its run directories too); elsewhere run directories' per-run files are
/// not (they are generated and not linked from anywhere else).
fn documents(root: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let results = root.join("results");
    let mut add_dir = |dir: &Path, depth: usize| {
        let everywhere = dir.starts_with(&results);
        let mut stack = vec![(dir.to_path_buf(), 0usize)];
        while let Some((d, k)) = stack.pop() {
            let Ok(entries) = std::fs::read_dir(&d) else {
                continue;
            };
            for e in entries.flatten() {
                let p = e.path();
                let name = e.file_name().to_string_lossy().to_string();
                if p.is_dir() {
                    let skipped = !everywhere && name == "runs";
                    if k < depth && !skipped && name != "target" && !name.starts_with('.') {
                        stack.push((p, k + 1));
                    }
                } else if name.ends_with(".md") {
                    out.push(p);
                }
            }
        }
    };
    add_dir(root, 0);
    add_dir(&results, usize::MAX);
    for d in [
        "docs",
        "runtime",
        "trainer/vendor",
        "tests/fixtures",
        "scenarios",
    ] {
        add_dir(&root.join(d), 1);
    }
    out.sort();
    out
}

/// The relative targets of `[text](target)` links in `text`, without their
/// `#anchor`.
fn relative_links(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("](") {
        rest = &rest[i + 2..];
        let Some(end) = rest.find(')') else { break };
        let target = rest[..end].trim();
        rest = &rest[end..];
        let external =
            target.contains("://") || target.starts_with('#') || target.starts_with("mailto:");
        if external || target.is_empty() || target.contains(char::is_whitespace) {
            continue;
        }
        let path = target.split('#').next().unwrap_or("");
        if !path.is_empty() {
            out.push(path.to_string());
        }
    }
    out
}

#[test]
fn every_relative_link_in_the_docs_resolves() {
    let root = workspace_root();
    let docs = documents(&root);
    assert!(docs.iter().any(|d| d.ends_with("README.md")));
    assert!(
        docs.iter().any(|d| d.ends_with("docs/mavlink.md")),
        "{docs:?}"
    );
    let mut broken = Vec::new();
    let mut checked = 0;
    for doc in &docs {
        let text = std::fs::read_to_string(doc).unwrap();
        for link in relative_links(&text) {
            checked += 1;
            let target = doc.parent().unwrap().join(&link);
            if !target.exists() {
                broken.push(format!(
                    "{}: {link}",
                    doc.strip_prefix(&root).unwrap().display()
                ));
            }
        }
    }
    assert!(checked > 20, "only {checked} links found");
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}

#[test]
fn the_link_reader_finds_what_it_should() {
    let t = "see [a](docs/a.md), [b](https://x.org), [c](#here), [d](b/c.md#sec) and ![e](f.png)";
    assert_eq!(relative_links(t), ["docs/a.md", "b/c.md", "f.png"]);
}
