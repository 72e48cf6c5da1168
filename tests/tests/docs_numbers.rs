//! The README's results come from the data: every decimal figure a bullet
//! of its "Results" section quotes is written in the results folder that
//! bullet links to (its `README.md` or `report.md`, whose tables the
//! collectors write from the runs and `tests/tests/study.rs` and
//! `tests/tests/experiment.rs` rebuild), or in the linked file itself.

use std::path::Path;
use swarmpilot_e2e::workspace_root;

/// The decimal numbers of `text` (`5.54`, `0.011`; not `3×8` or `40 000`).
fn decimals(text: &str) -> Vec<String> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let starts =
            b[i].is_ascii_digit() && (i == 0 || !(b[i - 1].is_ascii_digit() || b[i - 1] == b'.'));
        if !starts {
            i += 1;
            continue;
        }
        let mut j = i;
        while j < b.len() && b[j].is_ascii_digit() {
            j += 1;
        }
        if j + 1 < b.len() && b[j] == b'.' && b[j + 1].is_ascii_digit() {
            let mut k = j + 1;
            while k < b.len() && b[k].is_ascii_digit() {
                k += 1;
            }
            // `1.2.3` is a version, not a figure.
            if !(k < b.len() && b[k] == b'.' && k + 1 < b.len() && b[k + 1].is_ascii_digit()) {
                out.push(text[i..k].to_string());
            }
            j = k;
        }
        i = j.max(i + 1);
    }
    out
}

/// The relative `results/…` targets of the Markdown links in `text`.
fn results_links(text: &str) -> Vec<String> {
    text.split("](")
        .skip(1)
        .filter_map(|rest| rest.split(')').next())
        .filter(|t| t.starts_with("results/"))
        .map(str::to_string)
        .collect()
}

/// What a link's folder says: its README and report, and the file linked.
fn sources(root: &Path, link: &str) -> String {
    let target = root.join(link);
    let dir = if target.is_dir() {
        target.clone()
    } else {
        target.parent().unwrap().to_path_buf()
    };
    let mut text = String::new();
    for p in [dir.join("README.md"), dir.join("report.md"), target] {
        if p.is_file() {
            text.push_str(&std::fs::read_to_string(&p).unwrap_or_default());
        }
    }
    text
}

#[test]
fn the_readmes_results_are_quoted_from_the_results_folders() {
    let root = workspace_root();
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap();
    let start = readme
        .find("\n## Results\n")
        .expect("README.md has a Results section");
    let section = &readme[start + 1..];
    let section = &section[..section[3..].find("\n## ").map_or(section.len(), |e| e + 3)];
    let bullets: Vec<&str> = section.split("\n- ").skip(1).collect();
    assert!(bullets.len() >= 5, "Results bullets: {bullets:?}");
    let mut checked = 0;
    for b in bullets {
        let links = results_links(b);
        assert!(
            !links.is_empty(),
            "a Results bullet names no results folder: {b}"
        );
        let text: String = links.iter().map(|l| sources(&root, l)).collect();
        for n in decimals(b) {
            assert!(
                text.contains(&n),
                "README.md quotes {n}, which {links:?} do not hold:\n{b}"
            );
            checked += 1;
        }
    }
    assert!(checked >= 40, "only {checked} figures checked");
}

#[test]
fn decimals_are_found_and_versions_and_sizes_are_not() {
    assert_eq!(
        decimals("5.54 ± 0.11 s on 3×8, 40 000 episodes, torch 2.16.0, 1.24× greedy"),
        ["5.54", "0.11", "1.24"]
    );
    assert_eq!(
        results_links("see [a](results/x/README.md) and [b](docs/y.md)"),
        ["results/x/README.md"]
    );
}
