//! The tasks of TCP links: `tcpin` (a listener, one peer per accepted
//! connection) and `tcpout` (one connection, re-dialled when it drops).

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

use super::shared::LinkShared;
use super::stream::{pump, read_stream};
use super::{Outgoing, QUEUE};

/// A TCP client's outgoing queue and its reader task.
type TcpClient = (mpsc::Sender<Arc<Vec<u8>>>, JoinHandle<()>);

pub(super) async fn run_tcp_in(
    listener: TcpListener,
    shared: Arc<LinkShared>,
    mut cmds: mpsc::Receiver<Outgoing>,
) {
    let mut clients: HashMap<u32, TcpClient> = HashMap::new();
    let (gone_tx, mut gone_rx) = mpsc::unbounded_channel::<u32>();
    loop {
        tokio::select! {
            a = listener.accept() => match a {
                Ok((stream, addr)) => {
                    if shared.peers().len() >= shared.policy().max {
                        // Full: the connection is closed (dropped) at once.
                        shared.dropped();
                        continue;
                    }
                    let _ = stream.set_nodelay(true);
                    // Telemetry from the start unless signatures are
                    // required: then after a signed HEARTBEAT.
                    let idx = shared.add_fixed(addr, !shared.strict());
                    let (rd, mut wr) = stream.into_split();
                    let (tx, mut rx) = mpsc::channel::<Arc<Vec<u8>>>(QUEUE);
                    let sh = shared.clone();
                    let gone = gone_tx.clone();
                    let reader = tokio::spawn(async move {
                        if let Err(e) = read_stream(rd, &sh, idx).await {
                            sh.io_error("tcp read", &e);
                        }
                        let _ = gone.send(idx);
                    });
                    let sh = shared.clone();
                    tokio::spawn(async move {
                        while let Some(bytes) = rx.recv().await {
                            if let Err(e) = wr.write_all(&bytes).await {
                                sh.io_error("tcp write", &e);
                                break;
                            }
                            sh.sent(bytes.len());
                        }
                    });
                    clients.insert(idx, (tx, reader));
                }
                Err(e) => {
                    shared.io_error("tcp accept", &e);
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
            g = gone_rx.recv() => {
                if let Some(idx) = g {
                    clients.remove(&idx);
                    shared.remove_peer(idx);
                }
            }
            c = cmds.recv() => {
                let Some(out) = c else { break };
                for (idx, _) in shared.peers().destinations(out.dest) {
                    if let Some((tx, _)) = clients.get(&idx) {
                        if tx.try_send(out.bytes.clone()).is_err() {
                            shared.dropped();
                        }
                    }
                }
            }
        }
    }
    for (_, (_, reader)) in clients {
        reader.abort();
    }
}

pub(super) async fn run_tcp_out(
    addr: SocketAddr,
    shared: Arc<LinkShared>,
    mut cmds: mpsc::Receiver<Outgoing>,
) {
    loop {
        let stream = loop {
            tokio::select! {
                s = TcpStream::connect(addr) => match s {
                    Ok(s) => break s,
                    Err(e) => {
                        shared.io_error("tcp connect", &e);
                        tokio::time::sleep(Duration::from_secs(1)).await;
                    }
                },
                c = cmds.recv() => match c {
                    // Not connected: nobody to send to.
                    Some(_) => shared.dropped(),
                    None => return,
                },
            }
        };
        let _ = stream.set_nodelay(true);
        let idx = shared.add_fixed(addr, !shared.strict());
        let (rd, wr) = stream.into_split();
        let hub_closed = pump(rd, wr, &shared, &mut cmds, idx, "tcp").await;
        shared.remove_peer(idx);
        if hub_closed {
            return;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
}
