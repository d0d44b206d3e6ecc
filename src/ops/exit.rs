//! The exit codes of every subcommand, in one table: `--help` prints [`TABLE`], the README
//! repeats it, `plan`, `run`, `upload` and `download` return [`Exit`] values only.

/// What a skyrelay process ended with. The numbers are the process exit status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Exit {
    /// Done: plan printed, mission uploaded and verified, mission downloaded, or a run that
    /// reached its horizon end or was stopped by SIGINT/SIGTERM (the summary's `outcome` says
    /// which).
    Ok = 0,
    /// Bad input: arguments, log filter, mission file, waypoint file, or no plan for it.
    BadInput = 1,
    /// No link or no vehicle: cannot open the connection, no HEARTBEAT (or no position for the
    /// home check) within the timeout, or the vehicle's HEARTBEAT lost during a run.
    NoLink = 2,
    /// The mission protocol failed: upload, verification, download or set-current (the
    /// message names the step and what the vehicle now holds).
    MissionFailed = 3,
    /// Refused for this vehicle: the mission's S is too far from the vehicle's home, the plan
    /// is beyond the vehicle's limits or fence, or the autopilot is not one skyrelay flies.
    Refused = 4,
    /// Someone else took the vehicle (mode change, disarm, land): the daemon stopped
    /// commanding at once. A service must not be restarted after this.
    PilotTookOver = 5,
    /// The run failed on its own: a command the vehicle refused, the flight never started
    /// within --start-timeout-s, or an internal error.
    Fault = 6,
}

impl Exit {
    /// Every variant, in table order.
    pub const ALL: [Exit; 7] = [
        Exit::Ok,
        Exit::BadInput,
        Exit::NoLink,
        Exit::MissionFailed,
        Exit::Refused,
        Exit::PilotTookOver,
        Exit::Fault,
    ];

    /// The process exit status.
    pub const fn code(self) -> u8 {
        self as u8
    }

    /// One line of the table (without the number).
    pub fn meaning(self) -> &'static str {
        match self {
            Exit::Ok => "done (plan printed; upload verified; download written; run finished or stopped by SIGINT/SIGTERM)",
            Exit::BadInput => "bad input (arguments, log filter, mission or waypoint file, no plan)",
            Exit::NoLink => "no link or no vehicle (connection, HEARTBEAT, home position; HEARTBEAT lost in a run)",
            Exit::MissionFailed => "mission protocol failed (upload, verify, download, set-current)",
            Exit::Refused => "refused for this vehicle (S too far from home, vehicle limits or fence, autopilot)",
            Exit::PilotTookOver => "someone else took the vehicle (a pilot's or a failsafe's mode change, disarm, land): not restarted",
            Exit::Fault => "the run failed (command refused, flight never started, internal error)",
        }
    }
}

impl From<Exit> for std::process::ExitCode {
    fn from(e: Exit) -> Self {
        std::process::ExitCode::from(e.code())
    }
}

/// The table as printed after `--help` (and in the README's "Exit codes").
pub const TABLE: &str = "\
Exit codes (all subcommands):
  0  done (plan printed; upload verified; download written; run finished or stopped by SIGINT/SIGTERM)
  1  bad input (arguments, log filter, mission or waypoint file, no plan)
  2  no link or no vehicle (connection, HEARTBEAT, home position; HEARTBEAT lost in a run)
  3  mission protocol failed (upload, verify, download, set-current)
  4  refused for this vehicle (S too far from home, vehicle limits or fence, autopilot)
  5  someone else took the vehicle (a pilot's or a failsafe's mode change, disarm, land): not restarted
  6  the run failed (command refused, flight never started, internal error)
  101 a panic (a bug: please report it)";

#[cfg(test)]
mod tests {
    use super::*;

    /// The printed table is the enum: every variant's number and meaning, in order.
    #[test]
    fn table_matches_the_enum() {
        let lines: Vec<&str> = TABLE.lines().skip(1).collect();
        for (i, e) in Exit::ALL.iter().enumerate() {
            let want = format!("  {}  {}", e.code(), e.meaning());
            assert_eq!(lines[i], want);
        }
        assert_eq!(lines.len(), Exit::ALL.len() + 1);
        let mut codes: Vec<u8> = Exit::ALL.iter().map(|e| e.code()).collect();
        codes.dedup();
        assert_eq!(codes, (0..Exit::ALL.len() as u8).collect::<Vec<_>>());
    }
}
