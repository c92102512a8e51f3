//! Endpoint strings as MAVLink tools write them (`udpin:0.0.0.0:14550`,
//! `tcpout:127.0.0.1:5760`, `serial:/dev/ttyACM0:57600`).

use std::fmt;
use std::str::FromStr;

use thiserror::Error;

/// Where a link listens or connects.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Endpoint {
    /// Listen on a UDP port; answer every peer heard from.
    UdpIn { host: String, port: u16 },
    /// Send UDP datagrams to a fixed target (and accept its replies).
    UdpOut { host: String, port: u16 },
    /// Accept TCP clients.
    TcpIn { host: String, port: u16 },
    /// Connect to a TCP server (reconnecting when it goes away).
    TcpOut { host: String, port: u16 },
    /// A serial device at a baud rate.
    Serial { device: String, baud: u32 },
}

/// Why an endpoint string was refused.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum EndpointError {
    #[error("endpoint {0:?}: expected KIND:HOST:PORT (udpin, udpout, tcpin, tcpout) or serial:DEVICE:BAUD")]
    Shape(String),
    #[error("endpoint {input:?}: unknown kind {kind:?} (expected udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT or serial:DEVICE:BAUD)")]
    Kind { input: String, kind: String },
    #[error("endpoint {input:?}: empty host")]
    EmptyHost { input: String },
    #[error(
        "endpoint {input:?}: port {port:?} is not a number in 1..=65535 (0 = any, for udpin/tcpin)"
    )]
    Port { input: String, port: String },
    #[error("endpoint {input:?}: baud rate {baud:?} is not a positive number")]
    Baud { input: String, baud: String },
    #[error("endpoint {input:?}: empty serial device")]
    EmptyDevice { input: String },
}

impl Endpoint {
    /// `host:port` of a network endpoint (IPv6 hosts in brackets), `None` for serial.
    pub fn socket_addr_string(&self) -> Option<String> {
        match self {
            Endpoint::UdpIn { host, port }
            | Endpoint::UdpOut { host, port }
            | Endpoint::TcpIn { host, port }
            | Endpoint::TcpOut { host, port } => Some(if host.contains(':') {
                format!("[{host}]:{port}")
            } else {
                format!("{host}:{port}")
            }),
            Endpoint::Serial { .. } => None,
        }
    }
}

impl FromStr for Endpoint {
    type Err = EndpointError;

    fn from_str(input: &str) -> Result<Self, Self::Err> {
        let s = input.trim();
        let (kind, rest) = s
            .split_once(':')
            .ok_or_else(|| EndpointError::Shape(input.to_string()))?;
        // The last ':' separates the port (or baud): device paths and IPv6
        // hosts may contain ':' themselves.
        let (head, tail) = rest
            .rsplit_once(':')
            .ok_or_else(|| EndpointError::Shape(input.to_string()))?;
        let kind_lc = kind.to_ascii_lowercase();
        if kind_lc == "serial" {
            if head.is_empty() {
                return Err(EndpointError::EmptyDevice {
                    input: input.to_string(),
                });
            }
            let baud: u32 =
                tail.parse()
                    .ok()
                    .filter(|b| *b > 0)
                    .ok_or_else(|| EndpointError::Baud {
                        input: input.to_string(),
                        baud: tail.to_string(),
                    })?;
            return Ok(Endpoint::Serial {
                device: head.to_string(),
                baud,
            });
        }
        let host = head.trim_start_matches('[').trim_end_matches(']');
        if host.is_empty() {
            return Err(EndpointError::EmptyHost {
                input: input.to_string(),
            });
        }
        // Port 0 lets a listening link take any free port (tests, tools
        // that read the port back); a link that connects needs a real one.
        let listens = kind_lc == "udpin" || kind_lc == "tcpin";
        let port: u16 = tail
            .parse()
            .ok()
            .filter(|p| *p > 0 || listens)
            .ok_or_else(|| EndpointError::Port {
                input: input.to_string(),
                port: tail.to_string(),
            })?;
        let host = host.to_string();
        match kind_lc.as_str() {
            "udpin" => Ok(Endpoint::UdpIn { host, port }),
            "udpout" => Ok(Endpoint::UdpOut { host, port }),
            "tcpin" => Ok(Endpoint::TcpIn { host, port }),
            "tcpout" => Ok(Endpoint::TcpOut { host, port }),
            _ => Err(EndpointError::Kind {
                input: input.to_string(),
                kind: kind.to_string(),
            }),
        }
    }
}

impl fmt::Display for Endpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let kind = match self {
            Endpoint::UdpIn { .. } => "udpin",
            Endpoint::UdpOut { .. } => "udpout",
            Endpoint::TcpIn { .. } => "tcpin",
            Endpoint::TcpOut { .. } => "tcpout",
            Endpoint::Serial { device, baud } => return write!(f, "serial:{device}:{baud}"),
        };
        // Every non-serial variant has an address.
        write!(
            f,
            "{kind}:{}",
            self.socket_addr_string().unwrap_or_default()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_kind() {
        assert_eq!(
            "udpin:0.0.0.0:14550".parse::<Endpoint>().unwrap(),
            Endpoint::UdpIn {
                host: "0.0.0.0".into(),
                port: 14550
            }
        );
        assert_eq!(
            "udpout:127.0.0.1:14580".parse::<Endpoint>().unwrap(),
            Endpoint::UdpOut {
                host: "127.0.0.1".into(),
                port: 14580
            }
        );
        assert_eq!(
            "tcpin:localhost:5760".parse::<Endpoint>().unwrap(),
            Endpoint::TcpIn {
                host: "localhost".into(),
                port: 5760
            }
        );
        assert_eq!(
            "TCPOUT:10.0.0.2:5760".parse::<Endpoint>().unwrap(),
            Endpoint::TcpOut {
                host: "10.0.0.2".into(),
                port: 5760
            }
        );
        assert_eq!(
            "serial:/dev/ttyACM0:57600".parse::<Endpoint>().unwrap(),
            Endpoint::Serial {
                device: "/dev/ttyACM0".into(),
                baud: 57600
            }
        );
    }

    #[test]
    fn ipv6_hosts_and_display_round_trip() {
        let ep: Endpoint = "udpin:[::1]:14550".parse().unwrap();
        assert_eq!(
            ep,
            Endpoint::UdpIn {
                host: "::1".into(),
                port: 14550
            }
        );
        assert_eq!(ep.to_string(), "udpin:[::1]:14550");
        assert_eq!(ep.socket_addr_string().unwrap(), "[::1]:14550");
        for s in [
            "udpout:127.0.0.1:14580",
            "tcpin:0.0.0.0:5760",
            "serial:COM3:115200",
        ] {
            assert_eq!(s.parse::<Endpoint>().unwrap().to_string(), s);
        }
    }

    #[test]
    fn bad_strings_name_the_problem() {
        assert!(matches!(
            "14550".parse::<Endpoint>(),
            Err(EndpointError::Shape(_))
        ));
        assert!(matches!(
            "udpin:14550".parse::<Endpoint>(),
            Err(EndpointError::EmptyHost { .. }) | Err(EndpointError::Shape(_))
        ));
        assert!(matches!(
            "udp:127.0.0.1:14550".parse::<Endpoint>(),
            Err(EndpointError::Kind { kind, .. }) if kind == "udp"
        ));
        assert!(matches!(
            "udpin::14550".parse::<Endpoint>(),
            Err(EndpointError::EmptyHost { .. })
        ));
        assert!(matches!(
            "udpin:0.0.0.0:70000".parse::<Endpoint>(),
            Err(EndpointError::Port { port, .. }) if port == "70000"
        ));
        assert!(matches!(
            "tcpout:1.2.3.4:0".parse::<Endpoint>(),
            Err(EndpointError::Port { .. })
        ));
        // Listening on port 0 means "any free port".
        assert!("udpin:127.0.0.1:0".parse::<Endpoint>().is_ok());
        assert!(matches!(
            "serial:/dev/ttyUSB0:fast".parse::<Endpoint>(),
            Err(EndpointError::Baud { baud, .. }) if baud == "fast"
        ));
        assert!(matches!(
            "serial::57600".parse::<Endpoint>(),
            Err(EndpointError::EmptyDevice { .. })
        ));
        let msg = "udpin:0.0.0.0:x"
            .parse::<Endpoint>()
            .unwrap_err()
            .to_string();
        assert!(msg.contains("port \"x\""), "{msg}");
    }
}
