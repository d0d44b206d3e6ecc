//! systemd's sd_notify protocol, spoken directly: one datagram of `KEY=VALUE` lines to the
//! Unix socket named by `$NOTIFY_SOCKET` (a path, or `@name` for the abstract namespace).
//! Without `$NOTIFY_SOCKET` (not under systemd, or `Type=` is not `notify`) every call is a
//! no-op. A notification never blocks and never fails the caller: a send error is returned
//! for the caller to log, nothing more.
//!
//! `READY=1` once started, `WATCHDOG=1` at least every [`Notifier::watchdog_period`] (half of
//! systemd's `WatchdogSec`), `STATUS=...` for `systemctl status`, `STOPPING=1` when shutting
//! down.

use std::io;
use std::os::unix::net::UnixDatagram;
use std::time::Duration;

/// Where notifications go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NotifyAddr {
    Path(std::path::PathBuf),
    /// Linux abstract namespace (`$NOTIFY_SOCKET` = `@name`), without the `@`.
    Abstract(Vec<u8>),
}

impl NotifyAddr {
    /// Reads a `$NOTIFY_SOCKET` value; `None` when empty.
    pub fn parse(value: &str) -> Option<NotifyAddr> {
        if value.is_empty() {
            None
        } else if let Some(name) = value.strip_prefix('@') {
            Some(NotifyAddr::Abstract(name.as_bytes().to_vec()))
        } else {
            Some(NotifyAddr::Path(value.into()))
        }
    }
}

/// A handle on the notification socket (or nothing, outside systemd).
#[derive(Debug)]
pub struct Notifier {
    target: Option<(UnixDatagram, NotifyAddr)>,
    watchdog: Option<Duration>,
}

impl Notifier {
    /// From the environment: `$NOTIFY_SOCKET`, `$WATCHDOG_USEC` and `$WATCHDOG_PID`.
    pub fn from_env() -> io::Result<Notifier> {
        let addr = std::env::var("NOTIFY_SOCKET")
            .ok()
            .and_then(|v| NotifyAddr::parse(&v));
        let wd = watchdog_period(
            std::env::var("WATCHDOG_USEC").ok().as_deref(),
            std::env::var("WATCHDOG_PID").ok().as_deref(),
            std::process::id(),
        );
        Self::new(addr, wd)
    }

    /// A notifier sending to `addr` (none: a no-op notifier) with a watchdog period.
    pub fn new(addr: Option<NotifyAddr>, watchdog: Option<Duration>) -> io::Result<Notifier> {
        let target = match addr {
            None => None,
            Some(a) => {
                let s = UnixDatagram::unbound()?;
                s.set_nonblocking(true)?;
                Some((s, a))
            }
        };
        Ok(Notifier { target, watchdog })
    }

    /// A no-op notifier.
    pub fn disabled() -> Notifier {
        Notifier {
            target: None,
            watchdog: None,
        }
    }

    /// True under systemd with `Type=notify`.
    pub fn enabled(&self) -> bool {
        self.target.is_some()
    }

    /// How often to send `WATCHDOG=1`: half of `WatchdogSec` (systemd's advice), or `None`
    /// when the service has no watchdog.
    pub fn watchdog_period(&self) -> Option<Duration> {
        self.watchdog
    }

    /// Sends one notification (`KEY=VALUE` lines). `Ok(false)`: nothing to send to.
    pub fn notify(&self, state: &str) -> io::Result<bool> {
        let Some((sock, addr)) = &self.target else {
            return Ok(false);
        };
        match addr {
            NotifyAddr::Path(p) => sock.send_to(state.as_bytes(), p)?,
            NotifyAddr::Abstract(name) => {
                #[cfg(target_os = "linux")]
                {
                    use std::os::linux::net::SocketAddrExt as _;
                    let a = std::os::unix::net::SocketAddr::from_abstract_name(name)?;
                    sock.send_to_addr(state.as_bytes(), &a)?
                }
                #[cfg(not(target_os = "linux"))]
                {
                    let _ = name;
                    return Err(io::Error::new(
                        io::ErrorKind::Unsupported,
                        "abstract NOTIFY_SOCKET outside Linux",
                    ));
                }
            }
        };
        Ok(true)
    }

    /// `READY=1`: start-up is complete.
    pub fn ready(&self) -> io::Result<bool> {
        self.notify("READY=1")
    }

    /// `WATCHDOG=1`: still alive (send at least every [`watchdog_period`](Self::watchdog_period)).
    pub fn watchdog(&self) -> io::Result<bool> {
        self.notify("WATCHDOG=1")
    }

    /// `STATUS=...`: one line for `systemctl status` (newlines are replaced by spaces).
    pub fn status(&self, text: &str) -> io::Result<bool> {
        self.notify(&status_message(text))
    }

    /// `STOPPING=1`: shutting down.
    pub fn stopping(&self) -> io::Result<bool> {
        self.notify("STOPPING=1")
    }
}

/// The `STATUS=` datagram for `text` (one line).
pub(crate) fn status_message(text: &str) -> String {
    format!("STATUS={}", text.replace(['\n', '\r'], " "))
}

/// The watchdog ping period from `$WATCHDOG_USEC` / `$WATCHDOG_PID`: half the timeout, only
/// when the watchdog is meant for this process (`WATCHDOG_PID` absent or equal to `pid`).
pub fn watchdog_period(usec: Option<&str>, wd_pid: Option<&str>, pid: u32) -> Option<Duration> {
    let us: u64 = usec?.trim().parse().ok().filter(|&u| u > 0)?;
    if let Some(p) = wd_pid {
        if p.trim().parse::<u32>().ok() != Some(pid) {
            return None;
        }
    }
    Some(Duration::from_micros(us / 2))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn recv(s: &UnixDatagram) -> String {
        let mut buf = [0u8; 512];
        let n = s.recv(&mut buf).expect("a datagram");
        String::from_utf8_lossy(&buf[..n]).into_owned()
    }

    #[test]
    fn sends_each_state_to_a_path_socket() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify.sock");
        let sd = UnixDatagram::bind(&path).unwrap();
        sd.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let n = Notifier::new(
            NotifyAddr::parse(path.to_str().unwrap()),
            Some(Duration::from_secs(5)),
        )
        .unwrap();
        assert!(n.enabled());
        assert!(n.ready().unwrap());
        assert_eq!(recv(&sd), "READY=1");
        assert!(n.watchdog().unwrap());
        assert_eq!(recv(&sd), "WATCHDOG=1");
        assert!(n.status("flying\nplan 2").unwrap());
        assert_eq!(recv(&sd), "STATUS=flying plan 2");
        assert!(n.stopping().unwrap());
        assert_eq!(recv(&sd), "STOPPING=1");
        assert_eq!(n.watchdog_period(), Some(Duration::from_secs(5)));
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn sends_to_an_abstract_socket() {
        use std::os::linux::net::SocketAddrExt as _;
        let name = format!("skyrelay-test-{}", std::process::id());
        let a = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let sd = UnixDatagram::bind_addr(&a).unwrap();
        sd.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        let n = Notifier::new(NotifyAddr::parse(&format!("@{name}")), None).unwrap();
        assert!(n.ready().unwrap());
        assert_eq!(recv(&sd), "READY=1");
    }

    #[test]
    fn without_a_socket_nothing_is_sent() {
        let n = Notifier::disabled();
        assert!(!n.enabled());
        assert!(!n.ready().unwrap());
        assert_eq!(NotifyAddr::parse(""), None);
        // A socket nobody listens on: an error to log, not a panic.
        let n = Notifier::new(
            Some(NotifyAddr::Path("/nonexistent/skyrelay.sock".into())),
            None,
        )
        .unwrap();
        assert!(n.ready().is_err());
    }

    #[test]
    fn watchdog_period_is_half_the_timeout_for_this_pid() {
        assert_eq!(
            watchdog_period(Some("20000000"), None, 7),
            Some(Duration::from_secs(10))
        );
        assert_eq!(
            watchdog_period(Some("20000000"), Some("7"), 7),
            Some(Duration::from_secs(10))
        );
        assert_eq!(watchdog_period(Some("20000000"), Some("8"), 7), None);
        assert_eq!(watchdog_period(Some("0"), None, 7), None);
        assert_eq!(watchdog_period(Some("x"), None, 7), None);
        assert_eq!(watchdog_period(None, None, 7), None);
    }
}
