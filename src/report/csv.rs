//! A numeric table with a header row, written as CSV (INTERFACES.md §2
//! column names are the caller's business).

use std::io::Write;
use std::path::Path;

/// Columns of `f64`, one row per sample.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CsvTable {
    pub headers: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

impl CsvTable {
    pub fn new<S: Into<String>>(headers: impl IntoIterator<Item = S>) -> Self {
        Self {
            headers: headers.into_iter().map(Into::into).collect(),
            rows: Vec::new(),
        }
    }

    /// Append a row; it must have one value per header.
    pub fn push(&mut self, row: Vec<f64>) {
        debug_assert_eq!(row.len(), self.headers.len(), "row width");
        self.rows.push(row);
    }

    /// Index of a column by name.
    pub fn column_index(&self, name: &str) -> Option<usize> {
        self.headers.iter().position(|h| h == name)
    }

    /// One column's values.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let i = self.column_index(name)?;
        Some(self.rows.iter().map(|r| r[i]).collect())
    }

    /// Write to `path`. Numbers use Rust's shortest round-trip form, so a
    /// reader gets back exactly the value written.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(out, "{}", self.headers.join(","))?;
        let mut line = String::new();
        for row in &self.rows {
            line.clear();
            for (i, v) in row.iter().enumerate() {
                if i > 0 {
                    line.push(',');
                }
                use std::fmt::Write as _;
                let _ = write!(line, "{v}");
            }
            writeln!(out, "{line}")?;
        }
        out.flush()
    }

    /// Read a table written by [`CsvTable::write`] (or any numeric CSV with a
    /// header row).
    pub fn read(path: &Path) -> std::io::Result<Self> {
        let text = std::fs::read_to_string(path)?;
        let mut lines = text.lines();
        let headers: Vec<String> = lines
            .next()
            .ok_or_else(|| std::io::Error::other("empty CSV"))?
            .split(',')
            .map(|s| s.trim().to_string())
            .collect();
        let mut rows = Vec::new();
        for (n, line) in lines.enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let row: Result<Vec<f64>, _> =
                line.split(',').map(|s| s.trim().parse::<f64>()).collect();
            let row = row.map_err(|e| std::io::Error::other(format!("CSV line {}: {e}", n + 2)))?;
            if row.len() != headers.len() {
                return Err(std::io::Error::other(format!(
                    "CSV line {}: {} values for {} columns",
                    n + 2,
                    row.len(),
                    headers.len()
                )));
            }
            rows.push(row);
        }
        Ok(Self { headers, rows })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_then_read_gives_the_same_numbers() {
        let dir = std::env::temp_dir().join(format!("morphlink-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("t.csv");
        let mut t = CsvTable::new(["t", "x"]);
        t.push(vec![0.0, 0.1 + 0.2]);
        t.push(vec![0.001, -1e-17]);
        t.write(&p).unwrap();
        let back = CsvTable::read(&p).unwrap();
        assert_eq!(back, t);
        assert_eq!(back.column("x").unwrap()[0], 0.1 + 0.2);
        std::fs::write(&p, "a,b\n1,2,3\n").unwrap();
        assert!(CsvTable::read(&p).is_err());
    }
}
