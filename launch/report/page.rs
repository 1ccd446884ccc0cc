//! The report's Markdown page, and the named blocks it shares with the project README:
//! `<!-- report:NAME -->` … `<!-- /report:NAME -->`, the same text in both, so that the
//! README's result tables are the report's (`gprl report --readme README.md` rewrites
//! them; a test checks they agree).

use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::runs::Outcome;
use super::Scale;

/// The page being written.
pub struct Page {
    runs_root: PathBuf,
    scale: Scale,
    body: String,
    /// The named blocks, in page order.
    blocks: Vec<(String, String)>,
    /// The figures' file names, relative to the page.
    pub figures: Vec<String>,
}

impl Page {
    pub fn new(runs_root: &Path, scale: Scale) -> Self {
        Self {
            runs_root: runs_root.to_owned(),
            scale,
            body: String::new(),
            blocks: Vec::new(),
            figures: Vec::new(),
        }
    }

    pub fn heading(&mut self, level: usize, title: &str) {
        writeln!(self.body, "{} {title}\n", "#".repeat(level)).expect("write to String");
    }

    pub fn text(&mut self, text: &str) {
        writeln!(self.body, "{}\n", text.trim_end()).expect("write to String");
    }

    /// A figure (a PNG beside the page) with its caption.
    pub fn figure(&mut self, file: &str, caption: &str) {
        self.figures.push(file.to_owned());
        writeln!(self.body, "![{caption}]({file})\n\n*{caption}*\n").expect("write to String");
    }

    /// A block the README carries too.
    pub fn block(&mut self, name: &str, text: &str) {
        let text = text.trim_end().to_owned();
        writeln!(self.body, "{}\n", marked(name, &text)).expect("write to String");
        self.blocks.push((name.to_owned(), text));
    }

    /// Write `out/README.md`.
    pub fn finish(
        &self,
        out: &Path,
        outcome: Outcome,
        runs_seconds: f64,
        total_seconds: f64,
    ) -> Result<()> {
        let command = format!(
            "gprl report --seeds {}{} --runs {} --out {}",
            self.scale.seeds,
            if self.scale.quick { " --quick" } else { "" },
            self.runs_root.display(),
            out.display()
        );
        let mut page = String::new();
        writeln!(page, "# Reproduction report\n").expect("write to String");
        writeln!(
            page,
            "Jakab, Bócsi and Csató (2010), *Non-parametric value function approximation in \
             robotics*, reproduced by this project. Written by\n\n```\n{command}\n```\n\n\
             Every number below is computed from the run directories it names (under `{}`: \
             each holds `config.toml`, `metrics.csv` and `summary.json`); each table gives \
             the `gprl sweep` command that makes (or finds) its runs. Seeds 0–{} for every \
             configuration{}. This pass: {} runs made, {} reused, {:.0} s for the runs ({:.0} \
             CPU-seconds) and {:.0} s in all; load average {} (2-core machine shared with other jobs).\n",
            self.runs_root.display(),
            self.scale.seeds.saturating_sub(1),
            if self.scale.quick {
                "; **quick mode**: short runs, the numbers are not the paper's settings"
            } else {
                ""
            },
            outcome.ran,
            outcome.reused,
            runs_seconds,
            outcome.cpu_seconds,
            total_seconds,
            load_average()
        )
        .expect("write to String");
        page.push_str(&self.body);
        let path = out.join("README.md");
        fs::write(&path, page).with_context(|| format!("write {}", path.display()))
    }
}

fn marked(name: &str, text: &str) -> String {
    format!("<!-- report:{name} -->\n{text}\n<!-- /report:{name} -->")
}

/// `1.23 2.34 3.45` from /proc/loadavg, or `unknown`.
fn load_average() -> String {
    fs::read_to_string("/proc/loadavg")
        .ok()
        .map(|text| {
            text.split_whitespace()
                .take(3)
                .collect::<Vec<_>>()
                .join(" ")
        })
        .unwrap_or_else(|| "unknown".to_owned())
}

/// The named blocks of a Markdown text.
pub fn blocks_of(text: &str) -> Result<Vec<(String, String)>> {
    let mut blocks = Vec::new();
    let mut rest = text;
    while let Some(start) = rest.find("<!-- report:") {
        let after = &rest[start + "<!-- report:".len()..];
        let name_end = after.find(" -->").context("an unclosed block marker")?;
        let name = &after[..name_end];
        let body_start = name_end + " -->".len();
        let end_marker = format!("<!-- /report:{name} -->");
        let body_end = after
            .find(&end_marker)
            .with_context(|| format!("block {name} has no end marker"))?;
        if body_end < body_start {
            bail!("block {name} ends before it starts");
        }
        blocks.push((
            name.to_owned(),
            after[body_start..body_end].trim().to_owned(),
        ));
        rest = &after[body_end + end_marker.len()..];
    }
    Ok(blocks)
}

/// Every block of `readme` must be the report's block of the same name, word for word.
#[cfg(test)]
pub fn check_blocks(readme: &str, report: &str) -> Result<usize> {
    let theirs = blocks_of(report)?;
    let ours = blocks_of(readme)?;
    for (name, text) in &ours {
        match theirs.iter().find(|(n, _)| n == name) {
            None => bail!("the README's block {name} is not in the report"),
            Some((_, report_text)) if report_text != text => bail!(
                "the README's block {name} differs from the report's:\n--- README\n{text}\n--- report\n{report_text}"
            ),
            Some(_) => {}
        }
    }
    Ok(ours.len())
}

/// Replace every block of `readme` by the page's block of the same name.
pub fn update_blocks(readme: &str, page: &Page) -> Result<String> {
    let mut text = readme.to_owned();
    for (name, _) in blocks_of(readme)? {
        let Some((_, new)) = page.blocks.iter().find(|(n, _)| *n == name) else {
            bail!("the README's block {name} is not in the report");
        };
        let start_marker = format!("<!-- report:{name} -->");
        let end_marker = format!("<!-- /report:{name} -->");
        let start = text.find(&start_marker).context("marker vanished")?;
        let end = text.find(&end_marker).context("marker vanished")? + end_marker.len();
        text.replace_range(start..end, &marked(&name, new));
    }
    Ok(text)
}

/// A Markdown table.
pub fn table(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut text = format!("| {} |\n", header.join(" | "));
    text += &format!("|{}\n", "---|".repeat(header.len()));
    for row in rows {
        text += &format!("| {} |\n", row.join(" | "));
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pages that quote the report: the README and every docs page with a block.
    const QUOTING: [(&str, usize); 3] = [
        ("README.md", 7),
        ("docs/mountain-car.md", 6),
        ("docs/pole.md", 7),
    ];

    #[test]
    fn the_pages_result_blocks_are_the_committed_reports() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let read = |path: &Path| fs::read_to_string(path).expect("readable");
        let report = read(&root.join("docs/report/README.md"));
        for (page, expected) in QUOTING {
            let checked = check_blocks(&read(&root.join(page)), &report).unwrap_or_else(|err| {
                panic!(
                    "{page}: run `gprl report --seeds 10 --out docs/report --readme README.md \\
                     --readme docs/mountain-car.md --readme docs/pole.md`: {err}"
                )
            });
            assert_eq!(checked, expected, "{page} carries {expected} report blocks");
        }
        // A docs page that starts quoting the report must be checked here too.
        for entry in fs::read_dir(root.join("docs")).expect("docs/") {
            let path = entry.expect("docs entry").path();
            let name = format!(
                "docs/{}",
                path.file_name().unwrap_or_default().to_string_lossy()
            );
            if path.extension().is_some_and(|e| e == "md") && read(&path).contains("<!-- report:") {
                assert!(
                    QUOTING.iter().any(|(page, _)| *page == name),
                    "{name} has report blocks but is not checked"
                );
            }
        }
    }

    #[test]
    fn blocks_are_found_compared_and_replaced() {
        let report = "x\n<!-- report:a -->\n| 1 |\n<!-- /report:a -->\n<!-- report:b -->\nB\n<!-- /report:b -->\n";
        let readme = "intro\n<!-- report:b -->\nB\n<!-- /report:b -->\nend\n";
        assert_eq!(
            blocks_of(report).expect("blocks"),
            [
                ("a".to_owned(), "| 1 |".to_owned()),
                ("b".to_owned(), "B".to_owned())
            ]
        );
        assert_eq!(check_blocks(readme, report).expect("agree"), 1);
        assert!(check_blocks(&readme.replace("\nB\n", "\nC\n"), report).is_err());
        assert!(check_blocks("<!-- report:c -->\n<!-- /report:c -->", report).is_err());
        assert!(blocks_of("<!-- report:a -->\nno end").is_err());

        let mut page = Page::new(
            Path::new("runs"),
            Scale {
                seeds: 1,
                quick: true,
            },
        );
        page.block("b", "new B");
        assert_eq!(
            update_blocks(readme, &page).expect("update"),
            "intro\n<!-- report:b -->\nnew B\n<!-- /report:b -->\nend\n"
        );
    }
}
