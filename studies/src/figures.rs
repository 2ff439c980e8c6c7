//! Figures in the docs, regenerated rather than pasted: the machine a
//! measurement ran on, marker blocks in markdown that a re-run replaces
//! (`<!-- figures:NAME begin -->` .. `<!-- figures:NAME end -->`), and
//! `lightstage report benches`, which turns the benches' JSON summary lines
//! (`BENCH_JSON {...}`, collected by `docs/regen-figures.sh`) into tables.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::error::{Context, StudyResult, bail};
use lightstage_plot::machine::Machine;
use serde::Deserialize;

/// Prefix of a bench's machine-readable summary line.
pub const BENCH_PREFIX: &str = "BENCH_JSON ";

/// Largest summaries file read, bytes: a few hundred lines are expected.
const MAX_SUMMARIES_BYTES: u64 = 16 << 20;
/// Largest markdown file spliced, bytes.
const MAX_DOC_BYTES: u64 = 4 << 20;

fn begin_marker(name: &str) -> String {
    format!("<!-- figures:{name} begin -->")
}

fn end_marker(name: &str) -> String {
    format!("<!-- figures:{name} end -->")
}

/// Replaces what stands between every `name` marker pair in `text` with
/// `content`; returns the new text and how many blocks were replaced. An
/// unclosed block is an error naming the line.
pub fn splice(text: &str, name: &str, content: &str) -> StudyResult<(String, usize)> {
    let (begin, end) = (begin_marker(name), end_marker(name));
    let mut out = String::with_capacity(text.len() + content.len());
    let mut rest = text;
    let mut count = 0;
    while let Some(b) = rest.find(&begin) {
        let after = b + begin.len();
        let Some(e) = rest[after..].find(&end) else {
            let line = text[..text.len() - rest.len() + b].lines().count() + 1;
            bail!("line {line}: `{begin}` without `{end}`");
        };
        out.push_str(&rest[..after]);
        out.push('\n');
        out.push_str(content.trim_end());
        out.push('\n');
        out.push_str(&end);
        rest = &rest[after + e + end.len()..];
        count += 1;
    }
    out.push_str(rest);
    Ok((out, count))
}

/// Every markdown file under `dir`, sorted.
fn markdown_files(dir: &Path) -> StudyResult<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).with_context(|| d.display().to_string())? {
            let path = entry?.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "md") {
                out.push(path);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Splices `content` into every `name` block of the markdown under `docs`
/// (and the README beside it, if `docs` has a parent holding one); returns
/// the files changed.
pub fn splice_docs(docs: &Path, name: &str, content: &str) -> StudyResult<Vec<PathBuf>> {
    let mut files = markdown_files(docs)?;
    if let Some(readme) = docs.parent().map(|p| p.join("README.md"))
        && readme.is_file()
    {
        files.push(readme);
    }
    let mut changed = Vec::new();
    for path in files {
        let len = std::fs::metadata(&path)?.len();
        if len > MAX_DOC_BYTES {
            bail!(
                "{}: {len} bytes, the limit is {MAX_DOC_BYTES}",
                path.display()
            );
        }
        let text = std::fs::read_to_string(&path).with_context(|| path.display().to_string())?;
        let (new, n) = splice(&text, name, content).with_context(|| path.display().to_string())?;
        if n > 0 && new != text {
            std::fs::write(&path, new).with_context(|| path.display().to_string())?;
            changed.push(path);
        }
    }
    Ok(changed)
}

/// The names of every figure block in `text`.
pub fn block_names(text: &str) -> Vec<String> {
    text.match_indices("<!-- figures:")
        .filter_map(|(i, m)| {
            let rest = &text[i + m.len()..];
            let name = rest.split_whitespace().next()?;
            rest[name.len()..]
                .trim_start()
                .starts_with("begin -->")
                .then(|| name.to_string())
        })
        .collect()
}

/// One bench run's summary line.
#[derive(Debug, Clone, Deserialize)]
pub struct BenchSummary {
    pub bench: String,
    /// What one run did (sizes, rounds), as the bench words it.
    #[serde(default)]
    pub setup: String,
    pub figures: Vec<Figure>,
    /// Added by the regeneration script: the load average when the run began.
    #[serde(default)]
    pub load_average: String,
}

#[derive(Debug, Clone, Deserialize)]
pub struct Figure {
    pub name: String,
    pub value: f64,
    pub unit: String,
}

/// Reads `BENCH_JSON` lines; other lines are ignored.
pub fn parse_summaries(text: &str) -> StudyResult<Vec<BenchSummary>> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if let Some(json) = line.trim().strip_prefix(BENCH_PREFIX) {
            let s: BenchSummary =
                serde_json::from_str(json).with_context(|| format!("line {}", i + 1))?;
            out.push(s);
        }
    }
    Ok(out)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

use lightstage_plot::sig3;

/// The markdown table of one bench's runs: each figure's median and range
/// over the runs, in the order the bench printed them.
pub fn bench_table(runs: &[&BenchSummary], machine: &Machine) -> String {
    let mut order: Vec<(String, String)> = Vec::new();
    let mut values: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for run in runs {
        for f in &run.figures {
            if !values.contains_key(&f.name) {
                order.push((f.name.clone(), f.unit.clone()));
            }
            values.entry(f.name.clone()).or_default().push(f.value);
        }
    }
    let name = runs.first().map_or("", |r| r.bench.as_str());
    let mut md = String::new();
    let loads: Vec<&str> = runs.iter().map(|r| r.load_average.as_str()).collect();
    let _ = writeln!(
        md,
        "Regenerated by `docs/regen-figures.sh` ({name}: {} run{}; {}), {} on {} CPUs (nproc), {}. \
         Load average (1, 5, 15 min) at the start of each run: {}. The machine is shared with \
         other jobs, so the spread is part of the figure.\n",
        runs.len(),
        if runs.len() == 1 { "" } else { "s" },
        runs.first().map_or("", |r| r.setup.as_str()),
        machine.utc,
        machine.cpus,
        machine.cpu_model,
        if loads.iter().all(|l| l.is_empty()) {
            "not recorded".into()
        } else {
            loads.join("; ")
        }
    );
    md.push_str("| figure | median | min | max | unit |\n|---|---|---|---|---|\n");
    for (fig, unit) in &order {
        let mut v = values.get(fig).cloned().unwrap_or_default();
        let (lo, hi) = v
            .iter()
            .fold((f64::MAX, f64::MIN), |(lo, hi), x| (lo.min(*x), hi.max(*x)));
        let m = median(&mut v);
        let _ = writeln!(
            md,
            "| {fig} | {} | {} | {} | {unit} |",
            sig3(m),
            sig3(lo),
            sig3(hi)
        );
    }
    md
}

/// `lightstage report benches --summaries FILE --out DOCS`: every bench in
/// the file becomes the `figures:BENCH` block(s) under `DOCS`. A bench with
/// no block, or a block with no bench, is reported.
pub fn report_benches(summaries: &Path, docs: &Path) -> StudyResult<()> {
    let what = || format!("--summaries {}", summaries.display());
    let len = std::fs::metadata(summaries).with_context(what)?.len();
    if len > MAX_SUMMARIES_BYTES {
        bail!(
            "--summaries {}: {len} bytes, the limit is {MAX_SUMMARIES_BYTES}",
            summaries.display()
        );
    }
    let text = std::fs::read_to_string(summaries).with_context(what)?;
    let all = parse_summaries(&text).with_context(what)?;
    if all.is_empty() {
        bail!(
            "--summaries {}: no `{BENCH_PREFIX}` line",
            summaries.display()
        );
    }
    let machine = Machine::probe();
    let mut benches: Vec<&str> = all.iter().map(|s| s.bench.as_str()).collect();
    benches.sort_unstable();
    benches.dedup();
    let mut blocks: Vec<String> = Vec::new();
    for path in markdown_files(docs)? {
        blocks.extend(block_names(&std::fs::read_to_string(&path)?));
    }
    blocks.sort();
    blocks.dedup();
    // The reports fill their own blocks (`lightstage report KIND --docs`).
    let by_reports = [
        "envmap-resolution",
        "pattern-family",
        "pattern-study",
        "relight-cost",
        "node-shapes",
    ];
    for block in blocks
        .iter()
        .filter(|b| !benches.contains(&b.as_str()) && !by_reports.contains(&b.as_str()))
    {
        println!("figures:{block}: no bench summary for it here (left as it is)");
    }
    for bench in benches {
        let runs: Vec<&BenchSummary> = all.iter().filter(|s| s.bench == bench).collect();
        let changed = splice_docs(docs, bench, &bench_table(&runs, &machine))?;
        if changed.is_empty() {
            println!(
                "{bench}: {} runs, no `figures:{bench}` block changed",
                runs.len()
            );
        }
        for path in changed {
            println!("{bench}: {} runs -> {}", runs.len(), path.display());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splicing_replaces_every_block_and_is_idempotent() {
        let text = "a\n<!-- figures:x begin -->\nold\n<!-- figures:x end -->\nb\n\
                    <!-- figures:x begin --><!-- figures:x end -->\n<!-- figures:y begin -->keep<!-- figures:y end -->\n";
        let (once, n) = splice(text, "x", "new 1\n").unwrap();
        assert_eq!(n, 2);
        assert_eq!(
            once,
            "a\n<!-- figures:x begin -->\nnew 1\n<!-- figures:x end -->\nb\n\
             <!-- figures:x begin -->\nnew 1\n<!-- figures:x end -->\n<!-- figures:y begin -->keep<!-- figures:y end -->\n"
        );
        let (twice, _) = splice(&once, "x", "new 1").unwrap();
        assert_eq!(twice, once);
        assert_eq!(block_names(&once), ["x", "x", "y"]);
        let err = splice("\n\n<!-- figures:x begin -->\n", "x", "z")
            .unwrap_err()
            .to_string();
        assert!(err.contains("line 3"), "{err}");
    }

    #[test]
    fn a_bench_table_gives_median_and_range_of_each_figure_over_runs() {
        let line = |v: f64, load: &str| {
            format!(
                "noise\nBENCH_JSON {{\"bench\":\"b\",\"setup\":\"6 frames\",\"load_average\":\"{load}\",\
                 \"figures\":[{{\"name\":\"rate\",\"value\":{v},\"unit\":\"MB/s\"}},{{\"name\":\"ratio\",\"value\":{},\"unit\":\"\"}}]}}\n",
                v / 1000.0
            )
        };
        let text: String = [(4000.0, "1.0 1 1"), (4400.0, "5.0 4 3"), (4100.0, "2 2 2")]
            .iter()
            .map(|(v, l)| line(*v, l))
            .collect();
        let runs = parse_summaries(&text).unwrap();
        assert_eq!(runs.len(), 3);
        let refs: Vec<&BenchSummary> = runs.iter().collect();
        let machine = Machine {
            cpus: 2,
            cpu_model: "Test CPU".into(),
            load_average: "1 1 1".into(),
            utc: "2026-12-17 03:00 UTC".into(),
        };
        let md = bench_table(&refs, &machine);
        assert!(md.contains("| rate | 4100 | 4000 | 4400 | MB/s |"), "{md}");
        assert!(md.contains("| ratio | 4.10 | 4.00 | 4.40 |  |"), "{md}");
        assert!(md.contains("3 runs; 6 frames"), "{md}");
        assert!(md.contains("1.0 1 1; 5.0 4 3; 2 2 2"), "{md}");
        assert!(
            md.contains("2026-12-17 03:00 UTC on 2 CPUs (nproc), Test CPU"),
            "{md}"
        );
        assert!(parse_summaries("BENCH_JSON {").is_err());
    }

    #[test]
    fn three_significant_figures() {
        let v: Vec<String> = [4321.7, 43.217, 0.5556, 0.012345, 0.0001234, 0.0]
            .iter()
            .map(|v| sig3(*v))
            .collect();
        assert_eq!(v, ["4322", "43.2", "0.556", "0.0123", "1.23e-4", "0"]);
    }
}
