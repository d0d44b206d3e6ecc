//! flight.svg: planned and flown x(t), y(t), the queue and the rates overlaid (like plan.svg).

use super::recorder::FlightRecord;
use super::score::FlownScore;
use super::RecordError;

fn span(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(hi.abs() * 0.01).max(1e-6);
    (lo - pad, hi + pad)
}

/// Renders the record and its flown score. Time is mission time; "planned" is the first plan,
/// "in force" the plan the vehicle was following at each sample.
pub fn flight_svg(rec: &FlightRecord, flown: &FlownScore) -> Result<String, RecordError> {
    use plotters::prelude::*;
    let perr = |e: &dyn std::fmt::Display| RecordError::Write {
        path: "flight.svg".into(),
        message: e.to_string(),
    };
    let t_plan0 = rec.start_s();
    let planned: Vec<_> = rec
        .first_plan
        .iter()
        .flat_map(|p| p.slots.iter())
        .map(|s| (t_plan0 + s.t_s, s))
        .collect();
    let samples = &rec.samples;
    let covered: Vec<_> = flown.slots.iter().filter(|s| s.covered).collect();
    let (t0, t1) = span(
        samples
            .iter()
            .map(|s| s.t_s)
            .chain(planned.iter().map(|p| p.0))
            .chain(flown.slots.iter().map(|s| s.t_s)),
    );
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 1100)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| perr(&e))?;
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
        let root = root
            .titled(&title, ("sans-serif", 20))
            .map_err(|e| perr(&e))?;
        let areas = root.split_evenly((3, 1));
        macro_rules! legend {
            ($c:expr) => {
                $c.configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .draw()
                    .map_err(|e| perr(&e))?
            };
        }

        // (a) positions.
        let (lo, hi) = span(
            samples
                .iter()
                .flat_map(|s| [s.x_m, s.y_m])
                .chain(planned.iter().flat_map(|p| [p.1.x_m, p.1.y_m]))
                .chain([0.0, rec.mission.destination_distance_m()]),
        );
        let mut c = ChartBuilder::on(&areas[0])
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(70)
            .build_cartesian_2d(t0..t1, lo..hi)
            .map_err(|e| perr(&e))?;
        c.configure_mesh()
            .x_desc("mission time t (s)")
            .y_desc("position (m)")
            .draw()
            .map_err(|e| perr(&e))?;
        type Series<'a> = (String, RGBColor, u32, Vec<(f64, f64)>);
        let pos_series: Vec<Series> = vec![
            (
                "x planned (first plan)".into(),
                RGBColor(140, 170, 255),
                3,
                planned.iter().map(|p| (p.0, p.1.x_m)).collect(),
            ),
            (
                "y planned (first plan)".into(),
                RGBColor(150, 220, 150),
                3,
                planned.iter().map(|p| (p.0, p.1.y_m)).collect(),
            ),
            (
                "x in force".into(),
                RGBColor(120, 120, 120),
                1,
                samples
                    .iter()
                    .filter_map(|s| s.plan.map(|p| (s.t_s, p.x_m)))
                    .collect(),
            ),
            (
                "x flown".into(),
                BLUE,
                1,
                samples.iter().map(|s| (s.t_s, s.x_m)).collect(),
            ),
            (
                "y flown".into(),
                RGBColor(0, 130, 0),
                1,
                samples.iter().map(|s| (s.t_s, s.y_m)).collect(),
            ),
        ];
        for (label, color, w, pts) in pos_series {
            if pts.is_empty() {
                continue;
            }
            c.draw_series(LineSeries::new(pts, color.stroke_width(w)))
                .map_err(|e| perr(&e))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        }
        let dist = rec.mission.destination_distance_m();
        c.draw_series(LineSeries::new([(t0, dist), (t1, dist)], BLACK.mix(0.4)))
            .map_err(|e| perr(&e))?
            .label("D")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.4)));
        legend!(c);

        // (b) queue.
        let measured: Vec<(f64, f64)> = samples
            .iter()
            .filter_map(|s| s.queue_bits.map(|q| (s.t_s, q / 1e6)))
            .collect();
        let q_series: Vec<Series> = vec![
            (
                "Q planned (first plan)".into(),
                RGBColor(230, 150, 230),
                3,
                planned
                    .iter()
                    .map(|p| (p.0, p.1.queue_bits / 1e6))
                    .collect(),
            ),
            (
                "Q flown (exact score of the flown track)".into(),
                MAGENTA,
                1,
                covered
                    .iter()
                    .map(|s| (s.t_s, s.queue_bits / 1e6))
                    .collect(),
            ),
            ("Q measured (BUF_BITS)".into(), BLACK, 1, measured),
        ];
        let (_, qhi) = span(
            q_series
                .iter()
                .flat_map(|s| s.3.iter().map(|p| p.1))
                .chain([0.0]),
        );
        let mut c = ChartBuilder::on(&areas[1])
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(70)
            .build_cartesian_2d(t0..t1, 0.0..qhi.max(1e-3))
            .map_err(|e| perr(&e))?;
        c.configure_mesh()
            .x_desc("mission time t (s)")
            .y_desc("queue Q (Mbit)")
            .draw()
            .map_err(|e| perr(&e))?;
        for (label, color, w, pts) in q_series {
            if pts.is_empty() {
                continue;
            }
            c.draw_series(LineSeries::new(pts, color.stroke_width(w)))
                .map_err(|e| perr(&e))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        }
        legend!(c);

        // (c) rates.
        let orange = RGBColor(255, 140, 0);
        let r_series: Vec<Series> = vec![
            (
                "C_RD planned (first plan)".into(),
                RGBColor(255, 200, 140),
                3,
                planned.iter().map(|p| (p.0, p.1.c_rd_bps / 1e6)).collect(),
            ),
            (
                "R_FSO flown (S→R)".into(),
                BLUE,
                1,
                covered.iter().map(|s| (s.t_s, s.r_fso_bps / 1e6)).collect(),
            ),
            (
                "R_RF flown (R→D)".into(),
                RED,
                1,
                covered.iter().map(|s| (s.t_s, s.r_rf_bps / 1e6)).collect(),
            ),
            (
                "C_RD flown".into(),
                orange,
                1,
                covered.iter().map(|s| (s.t_s, s.c_rd_bps / 1e6)).collect(),
            ),
        ];
        let (_, rhi) = span(
            r_series
                .iter()
                .flat_map(|s| s.3.iter().map(|p| p.1))
                .chain([0.0]),
        );
        let mut c = ChartBuilder::on(&areas[2])
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(70)
            .build_cartesian_2d(t0..t1, 0.0..rhi.max(1e-3))
            .map_err(|e| perr(&e))?;
        c.configure_mesh()
            .x_desc("mission time t (s)")
            .y_desc("rate (Mbit/s)")
            .draw()
            .map_err(|e| perr(&e))?;
        for (label, color, w, pts) in r_series {
            if pts.is_empty() {
                continue;
            }
            c.draw_series(LineSeries::new(pts, color.stroke_width(w)))
                .map_err(|e| perr(&e))?
                .label(label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        }
        legend!(c);
        root.present().map_err(|e| perr(&e))?;
    }
    Ok(svg)
}
