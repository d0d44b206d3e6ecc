//! skyrelay: throughput-optimal trajectories for a buffered, full-duplex decode-and-forward
//! FSO/RF UAV relay (Lee, Park, Ko, Alouini), flown through MAVLink.
//!
//! The modules follow the data's path, each arrow one way: [`config`] → [`link`] → [`plan`]
//! → [`trajectory`] → [`mission`] → [`mavlink`] → [`daemon`]. The physics knows nothing of
//! MAVLink, the protocol code nothing of the paper, and only the daemon wires them and owns time.
//!
//! | module | its one job | must not know |
//! | --- | --- | --- |
//! | [`autopilot`] | the one Autopilot type: MAV_AUTOPILOT code, mission dialect, mode names | sockets, the paper |
//! | [`config`] | the mission file: sections with their defaults (`sections`), range checks (`validate`) | MAVLink, the planner |
//! | [`link`] | FSO and RF rate models (`fso`, `rf`) | MAVLink, the solver |
//! | [`plan`] | SCA over Clarabel: entry points, the convex step (`subproblem`), the outer loop (`sca`), starts (`multistart`), warm re-plans (`warm`), baselines, exact scoring | MAVLink, time, the vehicle |
//! | [`trajectory`] | the Plan and its continuous-time sampling | MAVLink, the solver |
//! | [`mission`] | from Plan to flyable mission: geodesy, waypoints, setpoints, limits, exports, plots (`plot`) | sockets, the paper's physics |
//! | [`mavlink`] | the link (`transport`, its wire in `transport::io`), the mission protocol (`mission`), telemetry, commands and setpoints (`guided`), parameters, home | the paper, the plan |
//! | [`daemon`] | a run: startup, takeoff, flight loop, re-plan task, setpoint stream, authority, shutdown | how a plan is computed or a message framed |
//! | [`record`] | flight records, the flown score, flight.svg | sockets |
//! | [`ops`] | exit codes, logging set-up, systemd notifications | the paper, MAVLink |
//!
//! The binary (`src/main.rs`, `src/cli/`) only parses arguments, calls into these modules and
//! prints; the clap derives live there.

pub mod autopilot;
pub mod config;
pub mod daemon;
pub mod link;
pub mod mavlink;
pub mod mission;
pub mod ops;
pub mod plan;
pub mod record;
pub mod trajectory;
