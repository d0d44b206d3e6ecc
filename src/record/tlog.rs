//! MAVLink telemetry logs (`.tlog`) as QGroundControl and MAVProxy write them: each frame is
//! preceded by its receive time, an 8-byte big-endian count of microseconds since the Unix
//! epoch. Frames are decoded with the `mavlink` crate (common dialect, CRC checked); frames of
//! other dialects, garbage and a truncated tail are skipped and counted, never fatal.
//! Framing only: this file knows nothing of the paper.

use super::track::GeoFix;
use super::RecordError;
use mavlink::dialects::common::{MavAutopilot, MavMessage, MavType};
use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};
use std::io::Write;
use std::path::Path;

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const IFLAG_SIGNED: u8 = 0x01;
const IFLAG_SYSID32: u8 = 0x02;
/// A frame whose CRC fails (a dialect we do not decode) is skipped whole when the next record
/// starts right after it with a receive time within this of its own, µs.
const NEXT_RECORD_WINDOW_US: u64 = 3_600_000_000;

/// One decoded record.
#[derive(Debug, Clone, PartialEq)]
pub struct TlogFrame {
    /// Receive time, µs since the Unix epoch.
    pub(crate) t_us: u64,
    pub header: MavHeader,
    pub msg: MavMessage,
}

/// What reading a log skipped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TlogStats {
    /// Frames decoded (common dialect, valid CRC).
    pub frames: usize,
    /// Well-formed frames whose CRC fails under the common dialect (other dialects' messages).
    pub undecoded_frames: usize,
    /// Bytes skipped while resynchronising (garbage, corruption).
    pub skipped_bytes: usize,
    /// The log ends inside a record.
    pub truncated: bool,
}

/// The length of the frame starting at `b[0]` (STX included), if its header is complete.
fn frame_len(b: &[u8]) -> Option<usize> {
    match *b.first()? {
        STX_V2 => {
            let (plen, flags) = (*b.get(1)? as usize, *b.get(2)?);
            let hdr = 9 + if flags & IFLAG_SYSID32 != 0 { 3 } else { 0 };
            let sig = if flags & IFLAG_SIGNED != 0 { 13 } else { 0 };
            Some(1 + hdr + plen + 2 + sig)
        }
        STX_V1 => Some(1 + 5 + *b.get(1)? as usize + 2),
        _ => None,
    }
}

/// Decodes one complete frame (exactly `b`), CRC checked.
fn decode(b: &[u8]) -> Option<(MavHeader, MavMessage)> {
    match b[0] {
        STX_V2 => {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.as_mut_slice().get_mut(..b.len())?.copy_from_slice(b);
            if !raw.has_valid_crc::<MavMessage>() {
                return None;
            }
            let msg =
                MavMessage::parse(MavlinkVersion::V2, raw.message_id(), raw.payload()).ok()?;
            let header = MavHeader {
                system_id: raw.system_id(),
                component_id: raw.component_id(),
                sequence: raw.sequence(),
            };
            Some((header, msg))
        }
        _ => {
            let mut raw = MAVLinkV1MessageRaw::new();
            raw.as_mut_slice().get_mut(..b.len())?.copy_from_slice(b);
            if !raw.has_valid_crc::<MavMessage>() {
                return None;
            }
            let msg = MavMessage::parse(MavlinkVersion::V1, raw.message_id().into(), raw.payload())
                .ok()?;
            let header = MavHeader {
                system_id: raw.system_id().into(),
                component_id: raw.component_id(),
                sequence: raw.sequence(),
            };
            Some((header, msg))
        }
    }
}

fn be_u64(b: &[u8]) -> Option<u64> {
    Some(u64::from_be_bytes(b.get(..8)?.try_into().ok()?))
}

/// Decodes every record of a log held in memory. After a record that does not decode, the
/// reader moves on byte by byte until the next record that does (resynchronisation); a log
/// whose last bytes decode to no record is reported as truncated.
pub(crate) fn parse_frames(bytes: &[u8]) -> (Vec<TlogFrame>, TlogStats) {
    let mut out = Vec::new();
    let mut st = TlogStats::default();
    let mut i = 0usize;
    // Bytes skipped since the last decoded record (a truncated tail when the log ends so).
    let mut since_good = 0usize;
    while i < bytes.len() {
        let rest = &bytes[i..];
        let t_us = be_u64(rest);
        let f = rest.get(8..).unwrap_or(&[]);
        let len = frame_len(f);
        let decoded = match (t_us, len) {
            (Some(t), Some(len)) if f.len() >= len => decode(&f[..len]).map(|d| (t, len, d)),
            _ => None,
        };
        if let Some((t_us, len, (header, msg))) = decoded {
            out.push(TlogFrame { t_us, header, msg });
            st.frames += 1;
            st.skipped_bytes += since_good;
            since_good = 0;
            i += 8 + len;
            continue;
        }
        // A complete frame that fails the common dialect's CRC, followed by a plausible next
        // record: a message of another dialect, skipped whole.
        if let (Some(t), Some(len)) = (t_us, len) {
            if let Some(next) = f.get(len..) {
                let plausible = be_u64(next).is_some_and(|u| u.abs_diff(t) < NEXT_RECORD_WINDOW_US)
                    && next.get(8).is_some_and(|&s| s == STX_V1 || s == STX_V2);
                if plausible {
                    st.undecoded_frames += 1;
                    st.skipped_bytes += since_good;
                    since_good = 0;
                    i += 8 + len;
                    continue;
                }
            }
        }
        i += 1;
        since_good += 1;
    }
    if since_good > 0 {
        st.truncated = true;
        st.skipped_bytes += since_good;
    }
    (out, st)
}

/// The vehicle's positions in a log.
#[derive(Debug, Clone, PartialEq)]
pub struct TlogPositions {
    /// The vehicle whose GLOBAL_POSITION_INT were kept.
    pub system_id: u32,
    pub component_id: Option<u8>,
    /// Fixes with `alt_m` above MSL; times in s since the first kept fix.
    pub msl: Vec<GeoFix>,
    /// The same fixes with `alt_m` the height above home (`relative_alt`).
    pub above_home: Vec<GeoFix>,
    /// Receive time of the first kept fix, µs since the Unix epoch.
    pub t0_us: u64,
    pub stats: TlogStats,
}

/// The vehicle's GLOBAL_POSITION_INT from decoded records: from `system_id` when given, else
/// from the first vehicle that sent a HEARTBEAT (not a ground station), else from the sender
/// of the first GLOBAL_POSITION_INT. Only the vehicle's autopilot component (the one whose
/// HEARTBEAT names an autopilot) counts when it is known; other systems are ignored, as are
/// fixes without a position (lat = lon = 0) and repeats of a vehicle time already seen.
pub fn positions(
    frames: &[TlogFrame],
    stats: TlogStats,
    system_id: Option<u32>,
) -> Option<TlogPositions> {
    let vehicle_hb = |h: &MavHeader, m: &MavMessage| match m {
        MavMessage::HEARTBEAT(hb) => {
            hb.mavtype != MavType::MAV_TYPE_GCS
                && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
                && system_id.is_none_or(|s| s == h.system_id)
        }
        _ => false,
    };
    let hb = frames.iter().find(|f| vehicle_hb(&f.header, &f.msg));
    let first_gpi = || {
        frames
            .iter()
            .find(|f| matches!(f.msg, MavMessage::GLOBAL_POSITION_INT(_)))
            .map(|f| f.header.system_id)
    };
    let sys = system_id
        .or(hb.map(|f| f.header.system_id))
        .or_else(first_gpi)?;
    let comp = hb.map(|f| f.header.component_id);
    let (mut msl, mut rel) = (Vec::new(), Vec::new());
    let mut t0_us = None;
    let mut last_boot_ms = None;
    for f in frames {
        let MavMessage::GLOBAL_POSITION_INT(g) = &f.msg else {
            continue;
        };
        if f.header.system_id != sys || comp.is_some_and(|c| c != f.header.component_id) {
            continue;
        }
        if (g.lat == 0 && g.lon == 0) || g.lat.abs() > 900_000_000 || g.lon.abs() > 1_800_000_000 {
            continue;
        }
        if last_boot_ms == Some(g.time_boot_ms) {
            continue;
        }
        last_boot_ms = Some(g.time_boot_ms);
        let t0 = *t0_us.get_or_insert(f.t_us);
        let fix = GeoFix {
            t_s: (f.t_us as f64 - t0 as f64) * 1e-6,
            lat_deg: g.lat as f64 * 1e-7,
            lon_deg: g.lon as f64 * 1e-7,
            alt_m: g.alt as f64 * 1e-3,
            vel_ned_mps: Some([g.vx as f64 * 0.01, g.vy as f64 * 0.01, g.vz as f64 * 0.01]),
        };
        msl.push(fix);
        rel.push(GeoFix {
            alt_m: g.relative_alt as f64 * 1e-3,
            ..fix
        });
    }
    Some(TlogPositions {
        system_id: sys,
        component_id: comp,
        msl,
        above_home: rel,
        t0_us: t0_us.unwrap_or(0),
        stats,
    })
}

/// Reads a .tlog file and returns the vehicle's positions (see [`positions`]).
pub fn read_positions(path: &Path, system_id: Option<u32>) -> Result<TlogPositions, RecordError> {
    let bytes = std::fs::read(path).map_err(|source| RecordError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let (frames, stats) = parse_frames(&bytes);
    let fmt = |message: String| RecordError::Format {
        path: path.display().to_string(),
        message,
    };
    if frames.is_empty() {
        return Err(fmt(format!(
            "no MAVLink frame found in {} bytes: not a .tlog (8-byte big-endian µs timestamp \
             before each frame)?",
            bytes.len()
        )));
    }
    let p = positions(&frames, stats, system_id).ok_or_else(|| {
        fmt(format!(
            "{} frames but no GLOBAL_POSITION_INT{}",
            frames.len(),
            system_id.map_or(String::new(), |s| format!(" from system {s}"))
        ))
    })?;
    if p.msl.len() < 2 {
        return Err(fmt(format!(
            "{} GLOBAL_POSITION_INT with a position from system {}: a track needs at least 2",
            p.msl.len(),
            p.system_id
        )));
    }
    Ok(p)
}

/// Writes records in the .tlog format (for tests and tools that record a flight).
pub struct TlogWriter<W: Write> {
    out: W,
}

impl<W: Write> TlogWriter<W> {
    /// A .tlog writer into `out`.
    pub fn new(out: W) -> Self {
        TlogWriter { out }
    }

    /// One MAVLink 2 record received at `t_us` (µs since the Unix epoch).
    pub fn write(&mut self, t_us: u64, header: MavHeader, msg: &MavMessage) -> std::io::Result<()> {
        self.out.write_all(&t_us.to_be_bytes())?;
        let mut buf = Vec::with_capacity(280);
        mavlink::write_versioned_msg(&mut buf, MavlinkVersion::V2, header, msg)
            .map_err(|e| std::io::Error::other(e.to_string()))?;
        self.out.write_all(&buf)
    }

    /// Raw bytes as received (a datagram, garbage for tests) after the timestamp `t_us`.
    pub fn write_raw(&mut self, t_us: u64, frame: &[u8]) -> std::io::Result<()> {
        self.out.write_all(&t_us.to_be_bytes())?;
        self.out.write_all(frame)
    }

    /// The writer's output.
    pub fn into_inner(self) -> W {
        self.out
    }
}
