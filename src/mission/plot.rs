//! Stacked time plots in one SVG (plan.svg, flight.svg): the plotters boilerplate written once.
//! Knows nothing of what is plotted.

use plotters::prelude::*;

/// One line of a panel: its legend label, its style, its points (t, value) and dots (t, value)
/// marked in its colour.
pub(crate) struct Line {
    pub label: String,
    pub(crate) style: ShapeStyle,
    pub(crate) points: Vec<(f64, f64)>,
    pub(crate) dots: Vec<(f64, f64)>,
}

impl Line {
    /// A line of `width` px in `color`.
    pub fn new(
        label: impl Into<String>,
        color: impl Color,
        width: u32,
        points: Vec<(f64, f64)>,
    ) -> Line {
        Line {
            label: label.into(),
            style: color.stroke_width(width),
            points,
            dots: Vec::new(),
        }
    }

    /// The line with dots at `dots`.
    pub(crate) fn with_dots(self, dots: Vec<(f64, f64)>) -> Line {
        Line { dots, ..self }
    }
}

/// One panel: the y axis's label and range, and its lines (in legend order).
pub(crate) struct Panel {
    pub(crate) y_desc: &'static str,
    pub(crate) y_range: (f64, f64),
    pub lines: Vec<Line>,
}

impl Panel {
    /// A panel with the y axis `y_desc` over `y_range`.
    pub fn new(y_desc: &'static str, y_range: (f64, f64), lines: Vec<Line>) -> Panel {
        Panel {
            y_desc,
            y_range,
            lines,
        }
    }
}

/// Range of the finite `vals`, padded by 5 % (at least 1 % of the largest magnitude); (0, 1)
/// when there is none.
pub fn span(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9 + hi.abs() * 0.01).max(1.0e-6);
    (lo - pad, hi + pad)
}

/// Renders `panels` stacked over the time span `t` (1000 px wide, 1100 px high), under
/// `title`, each with its legend; the error is plotters' message.
pub(crate) fn stacked_svg(
    title: &str,
    x_desc: &str,
    t: (f64, f64),
    panels: &[Panel],
) -> Result<String, String> {
    let perr = |e: &dyn std::fmt::Display| e.to_string();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 1100)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| perr(&e))?;
        let root = root
            .titled(title, ("sans-serif", 20))
            .map_err(|e| perr(&e))?;
        let areas = root.split_evenly((panels.len().max(1), 1));
        for (area, panel) in areas.iter().zip(panels) {
            let (lo, hi) = panel.y_range;
            let mut c = ChartBuilder::on(area)
                .margin(12)
                .x_label_area_size(35)
                .y_label_area_size(70)
                .build_cartesian_2d(t.0..t.1, lo..hi)
                .map_err(|e| perr(&e))?;
            c.configure_mesh()
                .x_desc(x_desc)
                .y_desc(panel.y_desc)
                .draw()
                .map_err(|e| perr(&e))?;
            for line in &panel.lines {
                let style = line.style;
                // The legend's key is 1 px whatever the line's width.
                let key = ShapeStyle {
                    stroke_width: 1,
                    ..style
                };
                c.draw_series(LineSeries::new(line.points.iter().copied(), style))
                    .map_err(|e| perr(&e))?
                    .label(line.label.as_str())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], key));
                if !line.dots.is_empty() {
                    let dot = style.filled();
                    c.draw_series(line.dots.iter().map(|&p| Circle::new(p, 3, dot)))
                        .map_err(|e| perr(&e))?;
                }
            }
            c.configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw()
                .map_err(|e| perr(&e))?;
        }
        root.present().map_err(|e| perr(&e))?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn span_pads_the_finite_values_and_defaults_to_unit() {
        assert_eq!(span([f64::NAN].into_iter()), (0.0, 1.0));
        let (lo, hi) = span([0.0, 10.0, f64::INFINITY].into_iter());
        assert!(
            (lo + 0.5).abs() < 1e-9 && (hi - 10.5).abs() < 1e-9,
            "{lo} {hi}"
        );
    }

    #[test]
    fn every_panel_line_and_dot_is_drawn() {
        let line = Line::new("alpha", BLUE, 3, vec![(0.0, 0.0), (1.0, 1.0)])
            .with_dots(vec![(0.5, 0.5), (0.7, 0.2)]);
        let panels = [
            Panel::new("first", (0.0, 1.0), vec![line]),
            Panel::new(
                "second",
                (0.0, 2.0),
                vec![Line::new("beta", RED, 1, vec![])],
            ),
        ];
        let svg = stacked_svg("title", "t (s)", (0.0, 1.0), &panels).unwrap();
        for text in ["title", "alpha", "beta", "first", "second", "t (s)"] {
            assert!(svg.contains(text), "{text} missing");
        }
        assert_eq!(svg.matches("<circle").count(), 2);
        assert!(svg.contains("stroke-width=\"3\""));
    }
}
