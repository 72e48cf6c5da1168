//! The README's results come from the data: every decimal figure a bullet
//! of its "Results" section quotes is written in the results folder that
//! bullet links to (its `README.md` or `report.md`, whose tables the
//! collectors write from the runs and `tests/tests/study.rs` and
//! `tests/tests/experiment.rs` rebuild), or in the linked file itself.
//! Likewise each published evaluation's "What came out": every figure it
//! quotes is in its own `report.md` (whose "Tests behind the text" holds
//! the p-values) or in a folder the section links to.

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

/// The p-values `text` quotes: the figure after `p = `, `p ≤ `, `p ≥ `,
/// `p < ` or `p ` (`p = 0.66`, `(p 0.029)`).
fn p_values(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (i, _) in text.match_indices('p') {
        if i > 0
            && text[..i]
                .chars()
                .next_back()
                .is_some_and(char::is_alphanumeric)
        {
            continue;
        }
        let rest = &text[i + 1..];
        let rest = ["  = ", " = ", " ≤ ", " ≥ ", " < ", " "]
            .iter()
            .find_map(|sep| rest.strip_prefix(sep))
            .unwrap_or("");
        if let Some(n) = decimals(rest)
            .first()
            .filter(|n| rest.starts_with(n.as_str()))
        {
            out.push(n.clone());
        }
    }
    out
}

/// The section of `page` under `heading` (`## …`), up to the next one.
fn section<'a>(page: &'a str, heading: &str) -> Option<&'a str> {
    let start = page.find(&format!("\n{heading}\n"))? + 1;
    let rest = &page[start..];
    Some(&rest[..rest[3..].find("\n## ").map_or(rest.len(), |e| e + 3)])
}

#[test]
fn the_evaluations_claims_are_quoted_from_their_reports() {
    let root = workspace_root();
    for dir in ["results", "results/headline-w3", "results/headline-8k"] {
        let dir = root.join(dir);
        let page = std::fs::read_to_string(dir.join("README.md")).unwrap();
        let claims = section(&page, "## What came out")
            .unwrap_or_else(|| panic!("{}: no \"What came out\"", dir.display()));
        // Its own report, and the folders the section links to.
        let mut report = std::fs::read_to_string(dir.join("report.md")).unwrap();
        for link in claims
            .split("](")
            .skip(1)
            .filter_map(|r| r.split(')').next())
        {
            if !link.contains("://") {
                report.push_str(&sources(&dir, link));
            }
        }
        let quoted = decimals(claims);
        // A rounded p-value (`p = 0.66`) is the report's `0.660`.
        let missing: Vec<&String> = quoted
            .iter()
            .filter(|n| !report.contains(n.as_str()) && !report.contains(&format!("{n}0")))
            .collect();
        assert!(
            missing.is_empty(),
            "{}/README.md quotes {missing:?}, which neither its report.md nor the folders \
             it links to hold",
            dir.display()
        );
        assert!(
            quoted.len() >= 30,
            "{}: only {} figures",
            dir.display(),
            quoted.len()
        );
        // A p-value must be one of the report's tests, to its digits.
        let tests = section(&report, "## Tests behind the text").expect("a tests section");
        let cells: Vec<&str> = tests.split('|').map(str::trim).collect();
        let wrong: Vec<String> = p_values(claims)
            .into_iter()
            .filter(|n| {
                let digits = n.len() - n.find('.').map_or(n.len(), |d| d + 1);
                !cells.iter().any(|c| {
                    let c = c.strip_prefix("< ").unwrap_or(c);
                    c == n || round_to(c, digits) == *n
                })
            })
            .collect();
        assert!(
            wrong.is_empty(),
            "{}/README.md quotes the p-values {wrong:?}, which its report's tests do not give",
            dir.display()
        );
    }
}

/// A decimal cell (`0.336`) rounded to `digits` decimals (`0.34`).
fn round_to(cell: &str, digits: usize) -> String {
    cell.parse::<f64>()
        .map_or(String::new(), |v| format!("{v:.digits$}"))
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
    assert_eq!(
        p_values("(p = 0.66), p ≤ 0.004, up 0.5, (p 0.029), p < 0.001, gap 1.2"),
        ["0.66", "0.004", "0.029", "0.001"]
    );
    assert_eq!(round_to("0.336", 2), "0.34");
}

/// The mean of a JSON array of numbers.
fn mean_of(v: &serde_json::Value) -> f64 {
    let xs: Vec<f64> = v
        .as_array()
        .expect("an array")
        .iter()
        .map(|x| x.as_f64().expect("a number"))
        .collect();
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// The arm of `folder`'s `int8/summary.json` behind a row and column of
/// its README's int8 table.
fn int8_arm(folder: &str, llm: bool, scenario: &str) -> String {
    match (folder, llm) {
        ("approach", false) => format!("{scenario}-claims"),
        ("approach", true) => format!("{scenario}-llm-claims"),
        (_, llm) => {
            let arm = if llm { "llm-w1-20" } else { "w1-20" };
            if scenario == "3x8" {
                arm.to_string()
            } else {
                format!("{scenario}-{arm}")
            }
        }
    }
}

/// The int8 tables of `results/quality/approach/` and `…/reward/` (the
/// blob's delay against the float policy's, pooled over the seeds) are
/// the ones their `int8/` evaluations give: every cell is recomputed from
/// `int8/summary.json`'s per-seed delays, and the summary's own pooled gap
/// agrees with them.
#[test]
fn the_int8_tables_are_computed_from_their_evaluations() {
    for folder in ["approach", "reward"] {
        let dir = workspace_root().join("results/quality").join(folder);
        let page = std::fs::read_to_string(dir.join("README.md")).unwrap();
        let data: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("int8/summary.json")).unwrap())
                .unwrap();
        let table = section(&page, "## The int8 blobs").expect("an int8 section");
        let mut checked = 0;
        for (row, llm) in [("| MAPPO |", false), ("| MAPPO-LLM |", true)] {
            let line = table
                .lines()
                .find(|l| l.starts_with(row))
                .unwrap_or_else(|| panic!("{folder}: no row {row}"));
            let cells: Vec<&str> = line.split('|').map(str::trim).skip(2).collect();
            for (scenario, cell) in ["3x8", "5x12", "8x20"].into_iter().zip(cells) {
                let key = int8_arm(folder, llm, scenario);
                let arm = &data[&key];
                let (int8, float) = (
                    mean_of(&arm["int8_delay_s"]),
                    mean_of(&arm["float_delay_s"]),
                );
                let gap = 100.0 * (int8 / float - 1.0);
                let stored = arm["pooled_gap_pct"].as_f64().expect("a pooled gap");
                assert!(
                    (gap - stored).abs() < 1e-6,
                    "{folder} {key}: the summary's pooled gap {stored} is not its delays' {gap}"
                );
                let sign = if gap < -0.005 {
                    "−"
                } else if gap > 0.005 {
                    "+"
                } else {
                    ""
                };
                let want = format!("{int8:.3} vs {float:.3} s ({sign}{:.2} %)", gap.abs());
                assert_eq!(cell, want, "{folder} {row} {scenario}");
                assert!(gap.abs() < 2.0, "{folder} {key}: {gap} % is outside 2 %");
                checked += 1;
            }
        }
        assert_eq!(checked, 6, "{folder}");
    }
}
