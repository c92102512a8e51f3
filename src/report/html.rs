//! A self-describing HTML page: headings, paragraphs, tables, images beside
//! it and links to the raw files. No scripts, no external assets, so it
//! opens from the file system in any browser.

use std::fmt::Write as _;
use std::path::Path;

/// One block of the page, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum Block {
    Heading(String),
    Paragraph(String),
    /// Header row, then rows; cells are text. `failing[i]` marks row `i`
    /// as failing its target (drawn red).
    Table {
        header: Vec<String>,
        rows: Vec<Vec<String>>,
        failing: Vec<bool>,
    },
    /// An image file relative to the page, with a caption.
    Image {
        src: String,
        caption: String,
    },
    /// Links (text, relative target).
    Links(Vec<(String, String)>),
    /// Preformatted text (e.g. the vehicle's status messages).
    Pre(String),
}

/// An HTML page under construction.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Page {
    pub title: String,
    pub blocks: Vec<Block>,
}

/// Escape text for HTML element content and attribute values.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;\
padding:0 1em;color:#222}table{border-collapse:collapse;margin:1em 0}\
td,th{border:1px solid #bbb;padding:4px 10px;text-align:left}th{background:#eee}\
tr.fail td{background:#fdd}img{max-width:100%;border:1px solid #ddd}\
figure{margin:1.5em 0}figcaption{color:#555;font-size:90%}pre{background:#f6f6f6;\
padding:8px;overflow-x:auto}";

impl Page {
    pub fn new(title: &str) -> Self {
        Self {
            title: title.into(),
            blocks: Vec::new(),
        }
    }

    pub fn push(&mut self, block: Block) -> &mut Self {
        self.blocks.push(block);
        self
    }

    /// The whole document.
    pub fn render(&self) -> String {
        let mut h = String::new();
        let _ = write!(
            h,
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
             <title>{}</title><style>{STYLE}</style></head><body>\n<h1>{}</h1>\n",
            escape(&self.title),
            escape(&self.title)
        );
        for b in &self.blocks {
            match b {
                Block::Heading(t) => {
                    let _ = writeln!(h, "<h2>{}</h2>", escape(t));
                }
                Block::Paragraph(t) => {
                    let _ = writeln!(h, "<p>{}</p>", escape(t));
                }
                Block::Table {
                    header,
                    rows,
                    failing,
                } => {
                    h.push_str("<table><tr>");
                    for c in header {
                        let _ = write!(h, "<th>{}</th>", escape(c));
                    }
                    h.push_str("</tr>\n");
                    for (i, r) in rows.iter().enumerate() {
                        let class = if failing.get(i).copied().unwrap_or(false) {
                            " class=\"fail\""
                        } else {
                            ""
                        };
                        let _ = write!(h, "<tr{class}>");
                        for c in r {
                            let _ = write!(h, "<td>{}</td>", escape(c));
                        }
                        h.push_str("</tr>\n");
                    }
                    h.push_str("</table>\n");
                }
                Block::Image { src, caption } => {
                    let _ = writeln!(
                        h,
                        "<figure><img src=\"{}\" alt=\"{}\"><figcaption>{}</figcaption></figure>",
                        escape(src),
                        escape(caption),
                        escape(caption)
                    );
                }
                Block::Links(links) => {
                    h.push_str("<ul>");
                    for (text, href) in links {
                        let _ = write!(
                            h,
                            "<li><a href=\"{}\">{}</a></li>",
                            escape(href),
                            escape(text)
                        );
                    }
                    h.push_str("</ul>\n");
                }
                Block::Pre(t) => {
                    let _ = writeln!(h, "<pre>{}</pre>", escape(t));
                }
            }
        }
        h.push_str("</body></html>\n");
        h
    }

    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        std::fs::write(path, self.render())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_escaped_and_failing_rows_marked() {
        let mut p = Page::new("a <b> & c");
        p.push(Block::Table {
            header: vec!["what".into(), "value".into()],
            rows: vec![vec!["x".into(), "1".into()], vec!["y\"".into(), "2".into()]],
            failing: vec![false, true],
        });
        p.push(Block::Image {
            src: "p.png".into(),
            caption: "it's".into(),
        });
        let h = p.render();
        assert!(h.contains("<title>a &lt;b&gt; &amp; c</title>"));
        assert!(h.contains("<tr><td>x</td><td>1</td></tr>"));
        assert!(h.contains("<tr class=\"fail\"><td>y&quot;</td><td>2</td></tr>"));
        assert!(h.contains("<img src=\"p.png\" alt=\"it&#39;s\">"));
        assert!(h.ends_with("</body></html>\n"));
    }
}
