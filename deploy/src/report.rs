//! `soil report FILE.md`: rewrites the tables of a markdown report from the run directories
//! they summarize, so the numbers cannot drift from the data. A table is a block
//!
//! ```text
//! <!-- soil summarize docs/results/door-*/ --threshold 80 -->
//! | run | task | ... |
//! <!-- /soil -->
//! ```
//!
//! whose body becomes the output of `soil summarize` with those arguments (run directories or
//! glob patterns, relative to the directory the command runs in, `--threshold N`,
//! `--by-setting`, `--versus A,B`). `--check` writes nothing and fails when a table is stale.

use crate::summarize::{
    markdown, markdown_by_setting, markdown_versus, parse_versus, summarize, DEFAULT_THRESHOLD,
};
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

const OPEN: &str = "<!-- soil summarize ";
const CLOSE: &str = "<!-- /soil -->";

/// `text` with every table block regenerated; patterns are resolved against `base`.
pub fn regenerate(text: &str, base: &Path) -> Result<String> {
    let mut out = String::with_capacity(text.len());
    let mut lines = text.split_inclusive('\n').enumerate();
    while let Some((no, line)) = lines.next() {
        out.push_str(line);
        let Some(args) = line
            .trim_end()
            .strip_prefix(OPEN)
            .and_then(|r| r.strip_suffix("-->"))
        else {
            continue;
        };
        let table = table(args, base)
            .with_context(|| format!("line {}: `soil summarize {}`", no + 1, args.trim()))?;
        // Skip the old body up to the closing marker, which is kept.
        let mut closed = false;
        for (_, old) in lines.by_ref() {
            if old.trim_end() == CLOSE {
                out.push_str(&table);
                out.push_str(old);
                closed = true;
                break;
            }
        }
        if !closed {
            bail!(
                "line {}: no `{CLOSE}` after the table's opening marker",
                no + 1
            );
        }
    }
    Ok(out)
}

/// Regenerates `path` in place (atomically), or with `check` only compares; returns whether
/// the file was (or would have been) changed.
pub fn update(path: &Path, check: bool) -> Result<bool> {
    let name = path.display();
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {name}"))?;
    let new = regenerate(&text, Path::new(".")).with_context(|| format!("{name}"))?;
    let changed = new != text;
    if changed && check {
        bail!("{name}: its tables are stale; run `soil report {name}`");
    }
    if changed {
        let tmp = path.with_extension("md.tmp");
        std::fs::write(&tmp, &new).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("replacing {name}"))?;
    }
    Ok(changed)
}

fn table(args: &str, base: &Path) -> Result<String> {
    let (mut threshold, mut by_setting, mut versus, mut runs) =
        (DEFAULT_THRESHOLD, false, None, Vec::<PathBuf>::new());
    let mut it = args.split_whitespace();
    while let Some(a) = it.next() {
        match a {
            "--threshold" => {
                let v = it.next().context("--threshold needs a value")?;
                threshold = v.parse().with_context(|| format!("--threshold {v}"))?;
            }
            "--by-setting" => by_setting = true,
            "--versus" => {
                let v = it
                    .next()
                    .context("--versus needs two methods, e.g. soil,dapg")?;
                versus = Some(parse_versus(v)?);
            }
            flag if flag.starts_with("--") => bail!("unknown option {flag}"),
            pattern => {
                let full = base.join(pattern);
                let mut found: Vec<PathBuf> = glob::glob(&full.to_string_lossy())
                    .with_context(|| format!("bad pattern {pattern}"))?
                    .collect::<Result<_, _>>()?;
                if found.is_empty() {
                    bail!("{pattern} matches no run directory");
                }
                found.sort();
                runs.extend(found);
            }
        }
    }
    let rows = runs
        .iter()
        .map(|r| summarize(r, threshold))
        .collect::<Result<Vec<_>>>()?;
    Ok(if let Some((a, b)) = versus {
        markdown_versus(&rows, &a, &b)
    } else if by_setting {
        markdown_by_setting(&rows)
    } else {
        markdown(&rows, threshold)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn root() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
    }

    #[test]
    fn the_committed_results_report_matches_its_run_directories() {
        let text = std::fs::read_to_string(root().join("docs/results.md")).unwrap();
        assert!(
            text.contains(OPEN),
            "docs/results.md has no generated table"
        );
        assert_eq!(
            regenerate(&text, &root()).unwrap(),
            text,
            "docs/results.md is stale: run `soil report docs/results.md`"
        );
    }

    #[test]
    fn a_stale_table_is_replaced_and_the_rest_is_kept() {
        let text = "# r\nbefore\n<!-- soil summarize docs/results/door-dapg/ --threshold 90 -->\n| old |\n| rows |\n<!-- /soil -->\nafter\n";
        let new = regenerate(text, &root()).unwrap();
        assert!(new.starts_with("# r\nbefore\n<!-- soil summarize docs/results/door-dapg/ --threshold 90 -->\n| run |"), "{new}");
        assert!(
            new.ends_with("<!-- /soil -->\nafter\n") && !new.contains("| old |"),
            "{new}"
        );
        assert!(
            new.contains("first iter ≥ 90 %") && new.contains("| door-dapg | door | dapg | 123 |"),
            "{new}"
        );
        assert_eq!(
            regenerate(&new, &root()).unwrap(),
            new,
            "regenerating twice changes nothing"
        );
    }

    #[test]
    fn bad_blocks_are_refused_with_the_line() {
        let err = |t: &str| format!("{:#}", regenerate(t, &root()).unwrap_err());
        let m = err("x\n<!-- soil summarize docs/results/door-dapg/ -->\n| t |\n");
        assert!(
            m.contains("line 2") && m.contains("no `<!-- /soil -->`"),
            "{m}"
        );
        let m = err("<!-- soil summarize docs/results/no-such-run-*/ -->\n<!-- /soil -->\n");
        assert!(
            m.contains("line 1") && m.contains("matches no run directory"),
            "{m}"
        );
        let m = err("<!-- soil summarize docs/results/door-dapg/ --thresh 3 -->\n<!-- /soil -->\n");
        assert!(m.contains("unknown option --thresh"), "{m}");
        let m =
            err("<!-- soil summarize docs/results/door-dapg/ --versus soil -->\n<!-- /soil -->\n");
        assert!(m.contains("--versus soil: give two methods"), "{m}");
    }
}
