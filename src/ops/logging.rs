//! Log set-up: which filter applies (`--log`, else `RUST_LOG`, else the subcommand's default),
//! strict checking of it, and when to colour. Everything here is pure; `main` installs the
//! subscriber.

/// Where the log filter came from (named in its error).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FilterSource {
    Flag,
    RustLog,
    Default,
}

impl FilterSource {
    fn name(self) -> &'static str {
        match self {
            FilterSource::Flag => "--log",
            FilterSource::RustLog => "RUST_LOG",
            FilterSource::Default => "the default log filter",
        }
    }
}

/// A rejected log filter.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{source_name} = {spec:?}: {reason}")]
pub struct FilterError {
    pub(crate) source_name: &'static str,
    pub spec: String,
    pub reason: String,
}

/// The levels a directive may name.
pub(crate) const LEVELS: [&str; 6] = ["off", "error", "warn", "info", "debug", "trace"];

fn is_level(s: &str) -> bool {
    LEVELS.iter().any(|l| l.eq_ignore_ascii_case(s))
}

fn is_target(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | ':' | '-' | '.'))
}

/// Checks a filter: comma-separated directives, each `LEVEL` or `TARGET=LEVEL` (e.g.
/// `info,skyrelay::mavlink=debug`). A bare word that is not a level is refused: tracing
/// would read `infoo` as a target name and silently log nothing of what was meant.
/// Span filters (`target[span]=level`) are passed to tracing's own parser. Returns the
/// filter with the blanks around directives removed (tracing's parser does not allow them).
pub(crate) fn check_filter(spec: &str) -> Result<String, String> {
    let directives: Vec<&str> = spec
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
        .collect();
    if directives.is_empty() {
        return Err(format!(
            "empty filter: allowed a level ({}) or TARGET=LEVEL directives, comma-separated",
            LEVELS.join(", ")
        ));
    }
    for &d in &directives {
        if d.contains('[') {
            continue; // span filters: tracing's parser below decides
        }
        match d.split_once('=') {
            None if is_level(d) => {}
            None => {
                return Err(format!(
                    "directive {d:?} is not a level (allowed: {}); to set a target's level \
                     write TARGET=LEVEL, e.g. skyrelay=debug",
                    LEVELS.join(", ")
                ))
            }
            Some((t, l)) => {
                if !is_target(t) {
                    return Err(format!(
                        "directive {d:?}: {t:?} is not a target (a module path such as skyrelay::daemon)"
                    ));
                }
                if !is_level(l) {
                    return Err(format!(
                        "directive {d:?}: level {l:?} is not one of {}",
                        LEVELS.join(", ")
                    ));
                }
            }
        }
    }
    let normal = directives.join(",");
    tracing_subscriber::EnvFilter::builder()
        .parse(&normal)
        .map(|_| normal.clone())
        .map_err(|e| e.to_string())
}

/// Picks the filter: `--log` if given, else a non-empty `RUST_LOG`, else `default`; checks it.
pub fn choose_filter(
    flag: Option<&str>,
    rust_log: Option<&str>,
    default: &str,
) -> Result<(String, FilterSource), FilterError> {
    let (spec, source) = match (flag, rust_log) {
        (Some(f), _) => (f, FilterSource::Flag),
        (None, Some(r)) if !r.trim().is_empty() => (r, FilterSource::RustLog),
        _ => (default, FilterSource::Default),
    };
    let normal = check_filter(spec).map_err(|reason| FilterError {
        source_name: source.name(),
        spec: spec.to_string(),
        reason,
    })?;
    Ok((normal, source))
}

/// The default filter of a subcommand: `run` reports its progress (info); the one-shot
/// commands print their result on stdout and log warnings only.
pub fn default_filter(subcommand: &str) -> &'static str {
    match subcommand {
        "run" => "info",
        _ => "warn",
    }
}

/// Colours only on a terminal, never under journald (`JOURNAL_STREAM` set: systemd connected
/// stderr to the journal) and never with `NO_COLOR` set.
pub fn use_ansi(stderr_is_tty: bool, journal_stream: bool, no_color: bool) -> bool {
    stderr_is_tty && !journal_stream && !no_color
}

/// Timestamps on every line, except under journald (which stamps each line itself).
pub fn use_timestamps(journal_stream: bool) -> bool {
    !journal_stream
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn good_filters_pass() {
        for ok in [
            "info",
            "WARN",
            "off",
            "info,skyrelay=debug",
            "skyrelay::daemon=trace, mavlink=warn",
            "warn,",
        ] {
            assert!(check_filter(ok).is_ok(), "{ok}: {:?}", check_filter(ok));
        }
        assert_eq!(
            check_filter(" info , skyrelay=debug ").unwrap(),
            "info,skyrelay=debug"
        );
    }

    #[test]
    fn bad_filters_are_refused_with_a_reason() {
        for (bad, says) in [
            ("infoo", "not a level"),
            ("", "empty filter"),
            (" , ", "empty filter"),
            ("skyrelay=loud", "level \"loud\""),
            ("=info", "not a target"),
            ("sky relay=info", "not a target"),
            ("skyrelay", "TARGET=LEVEL"),
        ] {
            let e = check_filter(bad).expect_err(bad);
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn flag_beats_rust_log_beats_default() {
        assert_eq!(
            choose_filter(Some("debug"), Some("trace"), "info").unwrap(),
            ("debug".into(), FilterSource::Flag)
        );
        assert_eq!(
            choose_filter(None, Some("trace"), "info").unwrap(),
            ("trace".into(), FilterSource::RustLog)
        );
        assert_eq!(
            choose_filter(None, Some("  "), "info").unwrap(),
            ("info".into(), FilterSource::Default)
        );
        assert_eq!(
            choose_filter(None, None, "warn").unwrap(),
            ("warn".into(), FilterSource::Default)
        );
        let e = choose_filter(None, Some("verbose"), "info").unwrap_err();
        assert!(e.to_string().starts_with("RUST_LOG = \"verbose\""), "{e}");
        let e = choose_filter(Some("x=y"), None, "info").unwrap_err();
        assert!(e.to_string().starts_with("--log = \"x=y\""), "{e}");
    }

    #[test]
    fn colour_and_time_rules() {
        assert!(use_ansi(true, false, false));
        assert!(!use_ansi(false, false, false));
        assert!(!use_ansi(true, true, false));
        assert!(!use_ansi(true, false, true));
        assert!(use_timestamps(false));
        assert!(!use_timestamps(true));
        assert_eq!(default_filter("run"), "info");
        assert_eq!(default_filter("upload"), "warn");
    }
}
