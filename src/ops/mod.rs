//! Running skyrelay as a service on a companion computer: the one exit-code table of every
//! subcommand ([`exit`]), the log set-up rules ([`logging`]) and systemd readiness and watchdog
//! notifications ([`notify`]). Knows neither the paper nor MAVLink.

pub mod exit;
pub mod logging;
pub mod notify;
