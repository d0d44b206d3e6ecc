//! flight.svg: planned and flown x(t), y(t), the queue and the rates overlaid (like plan.svg).

use super::recorder::FlightRecord;
use super::score::FlownScore;
use super::RecordError;
use crate::mission::plot::{self, Line, Panel};

/// The lines that have points (an absent series gets no legend entry).
fn present(lines: Vec<Line>) -> Vec<Line> {
    lines.into_iter().filter(|l| !l.points.is_empty()).collect()
}

/// The upper end of a panel's range over all its lines, from 0.
fn upper(lines: &[Line]) -> (f64, f64) {
    let (_, hi) = plot::span(
        lines
            .iter()
            .flat_map(|l| l.points.iter().map(|p| p.1))
            .chain([0.0]),
    );
    (0.0, hi.max(1e-3))
}

/// Renders the record and its flown score. Time is mission time; "planned" is the first plan,
/// "in force" the plan the vehicle was following at each sample.
pub(crate) fn flight_svg(rec: &FlightRecord, flown: &FlownScore) -> Result<String, RecordError> {
    use plotters::style::{Color, RGBColor, BLACK, BLUE, MAGENTA, RED};
    let t_plan0 = rec.start_s();
    let planned: Vec<_> = rec
        .first_plan
        .iter()
        .flat_map(|p| p.slots.iter())
        .map(|s| (t_plan0 + s.t_s, s))
        .collect();
    let samples = &rec.samples;
    let covered: Vec<_> = flown.slots.iter().filter(|s| s.covered).collect();
    let (t0, t1) = plot::span(
        samples
            .iter()
            .map(|s| s.t_s)
            .chain(planned.iter().map(|p| p.0))
            .chain(flown.slots.iter().map(|s| s.t_s)),
    );
    let title = match &rec.score {
        Some(s) => format!(
            "{} — flown {:.4e} / planned {:.4e} bit/s (ratio {:.3})",
            rec.mission.name, s.flown_avg_throughput_bps, s.planned_avg_throughput_bps, s.ratio
        ),
        None => format!(
            "{} — flown {:.4e} bit/s",
            rec.mission.name, flown.avg_throughput_bps
        ),
    };

    // (a) positions.
    let dist = rec.mission.destination_distance_m();
    let mut pos = present(vec![
        Line::new(
            "x planned (first plan)",
            RGBColor(140, 170, 255),
            3,
            planned.iter().map(|p| (p.0, p.1.x_m)).collect(),
        ),
        Line::new(
            "y planned (first plan)",
            RGBColor(150, 220, 150),
            3,
            planned.iter().map(|p| (p.0, p.1.y_m)).collect(),
        ),
        Line::new(
            "x in force",
            RGBColor(120, 120, 120),
            1,
            samples
                .iter()
                .filter_map(|s| s.plan.map(|p| (s.t_s, p.x_m)))
                .collect(),
        ),
        Line::new(
            "x flown",
            BLUE,
            1,
            samples.iter().map(|s| (s.t_s, s.x_m)).collect(),
        ),
        Line::new(
            "y flown",
            RGBColor(0, 130, 0),
            1,
            samples.iter().map(|s| (s.t_s, s.y_m)).collect(),
        ),
    ]);
    pos.push(Line::new(
        "D",
        BLACK.mix(0.4),
        1,
        vec![(t0, dist), (t1, dist)],
    ));
    let pos_range = plot::span(
        samples
            .iter()
            .flat_map(|s| [s.x_m, s.y_m])
            .chain(planned.iter().flat_map(|p| [p.1.x_m, p.1.y_m]))
            .chain([0.0, dist]),
    );

    // (b) queue.
    let queue = present(vec![
        Line::new(
            "Q planned (first plan)",
            RGBColor(230, 150, 230),
            3,
            planned
                .iter()
                .map(|p| (p.0, p.1.queue_bits / 1e6))
                .collect(),
        ),
        Line::new(
            "Q flown (exact score of the flown track)",
            MAGENTA,
            1,
            covered
                .iter()
                .map(|s| (s.t_s, s.queue_bits / 1e6))
                .collect(),
        ),
        Line::new(
            "Q measured (BUF_BITS)",
            BLACK,
            1,
            samples
                .iter()
                .filter_map(|s| s.queue_bits.map(|q| (s.t_s, q / 1e6)))
                .collect(),
        ),
    ]);

    // (c) rates.
    let rates = present(vec![
        Line::new(
            "C_RD planned (first plan)",
            RGBColor(255, 200, 140),
            3,
            planned.iter().map(|p| (p.0, p.1.c_rd_bps / 1e6)).collect(),
        ),
        Line::new(
            "R_FSO flown (S→R)",
            BLUE,
            1,
            covered.iter().map(|s| (s.t_s, s.r_fso_bps / 1e6)).collect(),
        ),
        Line::new(
            "R_RF flown (R→D)",
            RED,
            1,
            covered.iter().map(|s| (s.t_s, s.r_rf_bps / 1e6)).collect(),
        ),
        Line::new(
            "C_RD flown",
            RGBColor(255, 140, 0),
            1,
            covered.iter().map(|s| (s.t_s, s.c_rd_bps / 1e6)).collect(),
        ),
    ]);
    let panels = [
        Panel::new("position (m)", pos_range, pos),
        Panel::new("queue Q (Mbit)", upper(&queue), queue),
        Panel::new("rate (Mbit/s)", upper(&rates), rates),
    ];
    plot::stacked_svg(&title, "mission time t (s)", (t0, t1), &panels).map_err(|message| {
        RecordError::Write {
            path: "flight.svg".into(),
            message,
        }
    })
}
