//! `--flight-log FILE`: the pilot's record of every control step while
//! flying, as CSV (`CsvLayout::SERVICE` columns: the commander's phase, no
//! truth).
//!
//! The service only knows its estimate; the truth is the SITL's
//! `--truth-log`. Both carry the FC time (`t`, s since FC boot), so a report
//! joins them row by row (`morphlink demo` does).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::control::pilot::record::CsvLayout;
use crate::control::pilot::StepRecord;

/// The file's columns.
pub const LAYOUT: CsvLayout = CsvLayout::SERVICE;

/// Writes rows; a write error is reported once and stops the log, never
/// the control loop.
pub struct FlightLogWriter {
    out: Option<BufWriter<File>>,
    line: String,
}

impl FlightLogWriter {
    /// Create (truncate) the file and write the header.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let mut out = BufWriter::new(File::create(path)?);
        writeln!(out, "{}", LAYOUT.header())?;
        Ok(Self {
            out: Some(out),
            line: String::with_capacity(1024),
        })
    }

    pub fn write(&mut self, r: &StepRecord) {
        let Some(out) = self.out.as_mut() else { return };
        self.line.clear();
        LAYOUT.write_row(&mut self.line, r);
        if let Err(err) = out.write_all(self.line.as_bytes()) {
            tracing::error!("flight log: {err}; no more rows will be written");
            self.out = None;
        }
    }

    pub fn flush(&mut self) {
        if let Some(out) = self.out.as_mut() {
            if let Err(err) = out.flush() {
                tracing::error!("flight log: {err}");
                self.out = None;
            }
        }
    }
}

impl Drop for FlightLogWriter {
    fn drop(&mut self) {
        self.flush();
    }
}
