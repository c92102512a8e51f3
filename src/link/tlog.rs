//! `.tlog` telemetry logs, the format of MAVProxy and QGroundControl (and
//! read by pymavlink's `mavlogdump.py`): each record is an 8-byte
//! big-endian timestamp in microseconds since the Unix epoch followed by
//! one raw MAVLink frame.

use std::fs::File;
use std::io::{self, BufWriter, Read, Write};
use std::path::Path;
use std::time::{SystemTime, UNIX_EPOCH};

use thiserror::Error;

use super::frame::{FrameParser, Parsed};

#[derive(Debug, Error)]
pub enum TlogError {
    #[error("tlog {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: io::Error,
    },
    #[error("tlog write: {0}")]
    Write(#[from] io::Error),
    #[error("tlog record at byte {offset}: {reason}")]
    Corrupt { offset: usize, reason: String },
}

/// Microseconds since the Unix epoch, the tlog time base.
pub fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

/// Appends frames to a tlog.
#[derive(Debug)]
pub struct TlogWriter<W: Write> {
    out: W,
    records: u64,
}

impl TlogWriter<BufWriter<File>> {
    /// Create (truncate) a tlog file.
    pub fn create(path: &Path) -> Result<Self, TlogError> {
        let f = File::create(path).map_err(|source| TlogError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Ok(Self::new(BufWriter::new(f)))
    }
}

impl<W: Write> TlogWriter<W> {
    pub fn new(out: W) -> Self {
        Self { out, records: 0 }
    }

    /// Write one record. The frame is flushed at once so a crash loses at
    /// most the frame being written.
    pub fn write_frame(&mut self, time_us: u64, frame: &[u8]) -> Result<(), TlogError> {
        self.out.write_all(&time_us.to_be_bytes())?;
        self.out.write_all(frame)?;
        self.out.flush()?;
        self.records += 1;
        Ok(())
    }

    /// Box the sink, the form [`LinkHub::set_tlog`](super::LinkHub::set_tlog) takes.
    pub fn boxed(self) -> TlogWriter<Box<dyn Write + Send>>
    where
        W: Send + 'static,
    {
        TlogWriter {
            out: Box::new(self.out),
            records: self.records,
        }
    }

    /// Records written so far.
    pub fn records(&self) -> u64 {
        self.records
    }

    pub fn into_inner(self) -> W {
        self.out
    }
}

/// One record read back from a tlog.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlogRecord {
    pub time_us: u64,
    pub frame: Vec<u8>,
}

/// Read every record of a tlog held in memory.
pub fn read_tlog(bytes: &[u8]) -> Result<Vec<TlogRecord>, TlogError> {
    let mut out = Vec::new();
    let mut at = 0;
    while at < bytes.len() {
        if bytes.len() - at < 8 {
            return Err(TlogError::Corrupt {
                offset: at,
                reason: "truncated timestamp".into(),
            });
        }
        let mut ts = [0u8; 8];
        ts.copy_from_slice(&bytes[at..at + 8]);
        let rest = &bytes[at + 8..];
        // The frame's own length field tells where the next record starts.
        let mut p = FrameParser::new();
        let take = rest.len().min(super::frame::MAX_FRAME_LEN);
        p.push(&rest[..take]);
        match p.next_frame() {
            Some(Parsed::Frame(f)) => {
                at += 8 + f.raw.len();
                out.push(TlogRecord {
                    time_us: u64::from_be_bytes(ts),
                    frame: f.raw,
                });
            }
            _ => {
                return Err(TlogError::Corrupt {
                    offset: at + 8,
                    reason: "no valid MAVLink frame after the timestamp".into(),
                })
            }
        }
    }
    Ok(out)
}

/// Read a tlog file.
pub fn read_tlog_file(path: &Path) -> Result<Vec<TlogRecord>, TlogError> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| TlogError::Io {
            path: path.display().to_string(),
            source,
        })?;
    read_tlog(&bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::frame::encode_v2;
    use mavlink::dialects::common::{MavMessage, SYSTEM_TIME_DATA};
    use mavlink::MavHeader;

    #[test]
    fn records_are_big_endian_timestamp_then_frame() {
        let msg = MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
            time_unix_usec: 1,
            time_boot_ms: 2,
        });
        let f1 = encode_v2(MavHeader::default(), &msg);
        let f2 = encode_v2(
            MavHeader {
                sequence: 1,
                ..Default::default()
            },
            &msg,
        );
        let mut w = TlogWriter::new(Vec::new());
        w.write_frame(0x0102_0304_0506_0708, &f1).unwrap();
        w.write_frame(42, &f2).unwrap();
        assert_eq!(w.records(), 2);
        let bytes = w.into_inner();
        assert_eq!(&bytes[..8], &[1, 2, 3, 4, 5, 6, 7, 8]);
        assert_eq!(&bytes[8..8 + f1.len()], &f1[..]);
        let recs = read_tlog(&bytes).unwrap();
        assert_eq!(
            recs,
            vec![
                TlogRecord {
                    time_us: 0x0102_0304_0506_0708,
                    frame: f1
                },
                TlogRecord {
                    time_us: 42,
                    frame: f2
                }
            ]
        );
        assert!(matches!(
            read_tlog(&bytes[..bytes.len() - 1]),
            Err(TlogError::Corrupt { .. })
        ));
    }
}
