//! The FC over a serial port, end to end: `serve --fc serial:DEVICE:BAUD`
//! on one pseudo-terminal, the lockstep SITL (`morphlink-sitl --fc
//! serial:DEVICE:BAUD`) on another, and this test as the cable between
//! their masters (bytes copied verbatim both ways). Heartbeat, FC state,
//! arming and a take-off flown through it.
#![cfg(target_os = "linux")]

use std::fs::File;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::SocketAddr;
use std::os::fd::{FromRawFd, OwnedFd};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use mavlink::dialects::common::{MavCmd, MavMessage, MavModeFlag, MavResult};
use morphlink::gcs::command::command_long;
use morphlink_test_station::Station;

struct Proc(Child);
impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A pty pair in raw mode: (master, slave kept open, slave's path).
fn pty() -> (File, OwnedFd, String) {
    let (mut master, mut slave) = (-1, -1);
    // SAFETY: openpty writes two descriptors; null name/termios/winsize are allowed.
    let r = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            std::ptr::null_mut(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(r, 0, "openpty: {}", std::io::Error::last_os_error());
    // SAFETY: both descriptors are ours from openpty.
    let (master, slave) = unsafe { (File::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) };
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: the buffer is large enough and NUL-terminated by ttyname_r.
    let path = unsafe {
        assert_eq!(
            libc::ttyname_r(
                std::os::fd::AsRawFd::as_raw_fd(&slave),
                name.as_mut_ptr(),
                name.len()
            ),
            0
        );
        std::ffi::CStr::from_ptr(name.as_ptr())
            .to_string_lossy()
            .into_owned()
    };
    // Raw from the start: no echo of what the SITL sends before serve opens it.
    // SAFETY: termios is plain data, filled by tcgetattr.
    unsafe {
        let fd = std::os::fd::AsRawFd::as_raw_fd(&slave);
        let mut t: libc::termios = std::mem::zeroed();
        assert_eq!(libc::tcgetattr(fd, &mut t), 0);
        libc::cfmakeraw(&mut t);
        assert_eq!(libc::tcsetattr(fd, libc::TCSANOW, &t), 0);
    }
    (master, slave, path)
}

/// A null-modem cable between two pty masters: every byte one end's
/// program writes reaches the other's, verbatim, in both directions.
fn null_modem(a: File, b: File) {
    for (mut from, mut to) in [(a.try_clone().unwrap(), b.try_clone().unwrap()), (b, a)] {
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = from.read(&mut buf) {
                if n == 0 || to.write_all(&buf[..n]).is_err() {
                    return;
                }
            }
        });
    }
}

/// The shared test ground station, with the command this test sends.
struct Gcs(Station);

impl Gcs {
    fn wait<T>(&mut self, secs: f64, pick: impl FnMut(&MavMessage) -> Option<T>) -> T {
        self.0.wait(secs, pick)
    }

    fn command(&mut self, command: MavCmd, p: [f32; 7]) -> MavResult {
        self.0.send(&command_long(command, p, (1, 1), 0));
        self.wait(10.0, |m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
            _ => None,
        })
    }
}

#[test]
fn the_fc_over_a_serial_port_is_flown_like_over_udp() {
    // serve on one pty, the SITL on the other, the cable between them.
    let (serve_master, _serve_slave, serve_device) = pty();
    let (sitl_master, _sitl_slave, sitl_device) = pty();
    null_modem(serve_master, sitl_master);
    let mut serve = Command::new(env!("CARGO_BIN_EXE_morphlink"))
        .args(["serve", "--gcs", "udpin:127.0.0.1:0", "--fc"])
        .arg(format!("serial:{serve_device}:115200"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(serve.stdout.take().unwrap()).lines();
    let gcs_line = lines.next().unwrap().unwrap();
    let fc_line = lines.next().unwrap().unwrap();
    let _serve = Proc(serve);
    assert!(
        fc_line.starts_with(&format!("LISTEN fc serial:{serve_device}:115200")),
        "{fc_line}"
    );
    let gcs_addr: SocketAddr = gcs_line.split_whitespace().nth(3).unwrap().parse().unwrap();
    let sitl = env!("CARGO_BIN_EXE_morphlink").replace("/morphlink", "/morphlink-sitl");
    let _sitl = Proc(
        Command::new(sitl)
            .args([
                "--fc",
                &format!("serial:{sitl_device}:115200"),
                "--lockstep",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut g = Gcs(Station::connect(gcs_addr, Duration::from_millis(200)).unwrap());

    // The FC's state came in over the pty.
    g.wait(10.0, |m| {
        matches!(m, MavMessage::HEARTBEAT(_)).then_some(())
    });
    let z0 = g.wait(10.0, |m| match m {
        MavMessage::LOCAL_POSITION_NED(p) => Some(p.z),
        _ => None,
    });
    assert!(z0.abs() < 0.1, "on the ground: z {z0}");
    // Commands out and the flight back: arm, take off to 2 m.
    assert_eq!(
        g.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    g.wait(10.0, |m| match m {
        MavMessage::HEARTBEAT(h)
            if h.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED) =>
        {
            Some(())
        }
        _ => None,
    });
    assert_eq!(
        g.command(MavCmd::MAV_CMD_NAV_TAKEOFF, [0., 0., 0., 0., 0., 0., 2.0]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let up = g.wait(120.0, |m| match m {
        MavMessage::LOCAL_POSITION_NED(p) if p.z < -1.9 => Some(p.z),
        _ => None,
    });
    assert!(up > -2.2, "overshot to {up}");
}
