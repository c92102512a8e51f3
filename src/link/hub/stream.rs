//! Frames over a byte stream (a TCP connection, a serial line): the reader
//! that parses them out, and the pump that carries both ways for one peer.

use std::sync::Arc;
use std::time::Instant;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::mpsc;

use super::shared::{is_heartbeat, LinkShared};
use super::Outgoing;
use crate::link::frame::FrameParser;

/// Read frames from a stream until it closes.
pub(super) async fn read_stream<R: AsyncReadExt + Unpin>(
    mut rd: R,
    shared: &LinkShared,
    peer: u32,
) -> Result<(), std::io::Error> {
    let mut parser = FrameParser::new();
    let mut buf = vec![0u8; 4096];
    loop {
        let n = rd.read(&mut buf).await?;
        if n == 0 {
            return Ok(());
        }
        parser.push(&buf[..n]);
        while let Some(p) = parser.next_frame() {
            let Some(f) = shared.accept(p) else { continue };
            shared.peers().touch(peer, Instant::now(), is_heartbeat(&f));
            if !shared.forward(peer, f).await {
                return Ok(());
            }
        }
    }
}

/// Carry frames both ways on one byte stream with peer `idx` until it fails
/// (`false`: the caller may reconnect) or the hub closes the link (`true`).
pub(super) async fn pump<R, W>(
    rd: R,
    mut wr: W,
    shared: &Arc<LinkShared>,
    cmds: &mut mpsc::Receiver<Outgoing>,
    idx: u32,
    what: &str,
) -> bool
where
    R: AsyncReadExt + Unpin + Send + 'static,
    W: AsyncWriteExt + Unpin,
{
    let sh = shared.clone();
    let mut reader = tokio::spawn(async move { read_stream(rd, &sh, idx).await });
    loop {
        tokio::select! {
            r = &mut reader => {
                if let Ok(Err(e)) = r {
                    shared.io_error(&format!("{what} read"), &e);
                }
                return false;
            }
            c = cmds.recv() => {
                let Some(out) = c else {
                    reader.abort();
                    return true;
                };
                let to_us = shared.peers().destinations(out.dest).iter().any(|(i, _)| *i == idx);
                if to_us {
                    match wr.write_all(&out.bytes).await {
                        Ok(()) => shared.sent(out.bytes.len()),
                        Err(e) => {
                            shared.io_error(&format!("{what} write"), &e);
                            reader.abort();
                            return false;
                        }
                    }
                }
            }
        }
    }
}
