//! Path figures as SVG, one writer for every figure the project draws (the simulator's
//! `path.svg`, the reproduction figures, `msmr-server log report`): world axes in metres with
//! ticks and a light grid, the front's path under the others and the rear's on top (thinner and
//! dashed, so it shows where it lies on the front's), a legend, and an optional inset that
//! magnifies one place, such as the turn entry where the follower's transient is.
//!
//! Pure: a [`PathFigure`] in, an SVG document out.

pub mod heatmap;

use svg::Document;
use svg::node::element::{ClipPath, Definitions, Group, Line, Polyline, Rectangle, Text};

/// Width of the figure, px.
const WIDTH_PX: f64 = 800.0;
/// Largest height of the plot area, px.
const PLOT_MAX_HEIGHT_PX: f64 = 640.0;
/// Margins around the plot area, px: left (tick labels), right, top (title), bottom (labels).
const MARGIN_PX: (f64, f64, f64, f64) = (64.0, 16.0, 32.0, 48.0);
/// World margin around the paths, as a fraction of their extent.
const WORLD_MARGIN: f64 = 0.06;
/// Side of the inset, px.
const INSET_PX: f64 = 220.0;
/// Tick steps to choose from, m.
const STEPS_M: [f64; 12] = [
    0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.25, 0.5, 1.0, 2.0,
];
/// Most ticks along an axis.
const MAX_TICKS: f64 = 9.0;

/// One path drawn in the figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// Its legend entry, e.g. `"front"`.
    pub label: String,
    /// An SVG colour.
    pub colour: &'static str,
    /// World points (x, y), m.
    pub points: Vec<(f64, f64)>,
    /// Drawn thinner and dashed (the rear, on top of the front).
    pub dashed: bool,
}

/// A magnified square of the world, drawn in a corner of the figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Inset {
    /// Its centre, m.
    pub centre: (f64, f64),
    /// Half its side, m.
    pub half_side_m: f64,
    /// Its caption, e.g. `"turn entry"`.
    pub caption: String,
}

/// A figure of paths, drawn in order: the last trace is on top.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PathFigure {
    /// The title above the plot.
    pub title: String,
    /// The paths, bottom first.
    pub traces: Vec<Trace>,
    /// The magnified place, if any.
    pub inset: Option<Inset>,
}

/// A world-to-pixel mapping (world y up, SVG y down).
#[derive(Debug, Clone, Copy)]
struct Frame {
    x0: f64,
    y1: f64,
    scale: f64,
    left: f64,
    top: f64,
}

impl Frame {
    fn px(&self, (x, y): (f64, f64)) -> (f64, f64) {
        (
            self.left + (x - self.x0) * self.scale,
            self.top + (self.y1 - y) * self.scale,
        )
    }
}

/// The first place where `points` turn away from their initial direction by more than 5°,
/// after at least 5 cm: where a path's first turn begins. `None` for a straight path.
pub fn turn_entry(points: &[(f64, f64)]) -> Option<(f64, f64)> {
    const MIN_RUN_M: f64 = 0.05;
    const TURN_RAD: f64 = 5.0 * std::f64::consts::PI / 180.0;
    let &first = points.first()?;
    let start = points
        .iter()
        .position(|&(x, y)| (x - first.0).hypot(y - first.1) >= MIN_RUN_M)?;
    let heading = (points[start].1 - first.1).atan2(points[start].0 - first.0);
    points.windows(2).skip(start).find_map(|w| {
        let (a, b) = (w[0], w[1]);
        let step = (b.1 - a.1).atan2(b.0 - a.0);
        let off = (step - heading + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        (off.abs() > TURN_RAD).then_some(a)
    })
}

/// The tick step for an axis spanning `extent_m`.
fn tick_step(extent_m: f64) -> f64 {
    STEPS_M
        .iter()
        .copied()
        .find(|step| extent_m / step <= MAX_TICKS)
        .unwrap_or(5.0)
}

/// A tick label with as many decimals as the step needs.
fn tick_label(value: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10()).ceil() as usize + usize::from(step == 0.25)
    };
    // -0.0 reads as 0.
    let value = if value.abs() < step * 1e-6 {
        0.0
    } else {
        value
    };
    format!("{value:.decimals$}")
}

/// The ticks of `[lo, hi]`: multiples of `step` within it.
fn ticks(lo: f64, hi: f64, step: f64) -> impl Iterator<Item = f64> {
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(move |k| k as f64 * step)
}

/// Points as an SVG `points` attribute in pixels, dropping those less than `min_px` from the
/// previous one (a figure needs no more).
fn polyline_points(points: &[(f64, f64)], frame: &Frame, min_px: f64) -> String {
    let mut out = String::with_capacity(points.len() * 12);
    let mut last: Option<(f64, f64)> = None;
    for (i, &p) in points.iter().enumerate() {
        let (x, y) = frame.px(p);
        let keep =
            i + 1 == points.len() || last.is_none_or(|(lx, ly)| (x - lx).hypot(y - ly) >= min_px);
        if keep {
            out.push_str(&format!("{x:.1},{y:.1} "));
            last = Some((x, y));
        }
    }
    out
}

fn trace_line(trace: &Trace, frame: &Frame, min_px: f64, width_px: f64) -> Polyline {
    let line = Polyline::new()
        .set("points", polyline_points(&trace.points, frame, min_px))
        .set("fill", "none")
        .set("stroke", trace.colour)
        .set("stroke-linejoin", "round");
    if trace.dashed {
        line.set("stroke-width", width_px * 0.6).set(
            "stroke-dasharray",
            format!("{} {}", 4.0 * width_px, 2.5 * width_px),
        )
    } else {
        line.set("stroke-width", width_px)
    }
}

fn text(content: impl Into<String>, x: f64, y: f64, size: f64, anchor: &str) -> Text {
    Text::new(content.into())
        .set("x", format!("{x:.1}"))
        .set("y", format!("{y:.1}"))
        .set("font-family", "sans-serif")
        .set("font-size", size)
        .set("text-anchor", anchor.to_owned())
}

fn line(a: (f64, f64), b: (f64, f64), colour: &str, width: f64) -> Line {
    Line::new()
        .set("x1", format!("{:.1}", a.0))
        .set("y1", format!("{:.1}", a.1))
        .set("x2", format!("{:.1}", b.0))
        .set("y2", format!("{:.1}", b.1))
        .set("stroke", colour.to_owned())
        .set("stroke-width", width)
}

impl PathFigure {
    /// The figure as an SVG document.
    pub fn to_svg(&self) -> Document {
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for &(x, y) in self.traces.iter().flat_map(|t| &t.points) {
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
        }
        if x0 > x1 {
            (x0, y0, x1, y1) = (0.0, 0.0, 1.0, 1.0);
        }
        // A square at least 10 cm across, with a margin.
        let span = (x1 - x0).max(y1 - y0).max(0.1);
        let pad = span * WORLD_MARGIN;
        let (x0, y0, x1, y1) = (x0 - pad, y0 - pad, x1 + pad, y1 + pad);
        let (left, right, top, bottom) = MARGIN_PX;
        let plot_w = WIDTH_PX - left - right;
        let scale = (plot_w / (x1 - x0)).min(PLOT_MAX_HEIGHT_PX / (y1 - y0));
        let (plot_w, plot_h) = ((x1 - x0) * scale, (y1 - y0) * scale);
        let height = top + plot_h + bottom;
        let frame = Frame {
            x0,
            y1,
            scale,
            left,
            top,
        };
        let mut doc = Document::new()
            .set("viewBox", (0.0, 0.0, WIDTH_PX, height.round()))
            .set("width", WIDTH_PX)
            .set("height", height.round())
            .add(
                Rectangle::new()
                    .set("width", "100%")
                    .set("height", "100%")
                    .set("fill", "white"),
            );

        // Grid, ticks and labels: one step for both axes, so squares stay square.
        let step = tick_step((x1 - x0).max(y1 - y0));
        let mut axes = Group::new().set("class", "axes");
        for x in ticks(x0, x1, step) {
            let (px, _) = frame.px((x, y0));
            axes = axes
                .add(line((px, top), (px, top + plot_h), "#e4e4e4", 1.0))
                .add(line(
                    (px, top + plot_h),
                    (px, top + plot_h + 5.0),
                    "black",
                    1.0,
                ))
                .add(text(
                    tick_label(x, step),
                    px,
                    top + plot_h + 18.0,
                    12.0,
                    "middle",
                ));
        }
        for y in ticks(y0, y1, step) {
            let (_, py) = frame.px((x0, y));
            axes = axes
                .add(line((left, py), (left + plot_w, py), "#e4e4e4", 1.0))
                .add(line((left - 5.0, py), (left, py), "black", 1.0))
                .add(text(tick_label(y, step), left - 8.0, py + 4.0, 12.0, "end"));
        }
        axes = axes
            .add(
                Rectangle::new()
                    .set("x", left)
                    .set("y", top)
                    .set("width", format!("{plot_w:.1}"))
                    .set("height", format!("{plot_h:.1}"))
                    .set("fill", "none")
                    .set("stroke", "black"),
            )
            .add(text(
                "x (m)",
                left + plot_w / 2.0,
                height - 10.0,
                13.0,
                "middle",
            ))
            .add(text("y (m)", 16.0, top + plot_h / 2.0, 13.0, "middle").set(
                "transform",
                format!("rotate(-90 16 {:.1})", top + plot_h / 2.0),
            ))
            .add(text(self.title.clone(), left, top - 12.0, 14.0, "start"));
        doc = doc.add(axes);

        let mut paths = Group::new().set("class", "paths");
        for trace in &self.traces {
            paths = paths.add(trace_line(trace, &frame, 0.75, 2.0));
        }
        doc = doc.add(paths);

        // Legend, top left inside the plot.
        let mut legend = Group::new().set("class", "legend");
        for (i, trace) in self.traces.iter().enumerate() {
            let y = top + 18.0 + 16.0 * i as f64;
            let swatch = Trace {
                points: Vec::new(),
                ..trace.clone()
            };
            let sample = trace_line(&swatch, &frame, 0.0, 2.0).set(
                "points",
                format!("{:.1},{y:.1} {:.1},{y:.1}", left + 10.0, left + 34.0),
            );
            legend = legend.add(sample).add(text(
                trace.label.clone(),
                left + 40.0,
                y + 4.0,
                12.0,
                "start",
            ));
        }
        doc = doc.add(legend);

        if let Some(inset) = &self.inset {
            doc = self.add_inset(doc, inset, &frame, (left + plot_w, top));
        }
        doc
    }

    /// Draws `inset` in the plot's top-right corner (`corner`), and marks its square on the
    /// main plot.
    fn add_inset(
        &self,
        doc: Document,
        inset: &Inset,
        main: &Frame,
        corner: (f64, f64),
    ) -> Document {
        let (cx, cy) = inset.centre;
        let h = inset.half_side_m.max(1e-3);
        // The marked square on the main plot.
        let (mx, my) = main.px((cx - h, cy + h));
        let marked = Rectangle::new()
            .set("x", format!("{mx:.1}"))
            .set("y", format!("{my:.1}"))
            .set("width", format!("{:.1}", 2.0 * h * main.scale))
            .set("height", format!("{:.1}", 2.0 * h * main.scale))
            .set("fill", "none")
            .set("stroke", "#555")
            .set("stroke-dasharray", "3 2");
        let (left, top) = (corner.0 - INSET_PX - 8.0, corner.1 + 8.0);
        let frame = Frame {
            x0: cx - h,
            y1: cy + h,
            scale: INSET_PX / (2.0 * h),
            left,
            top,
        };
        let clip = ClipPath::new().set("id", "inset-clip").add(
            Rectangle::new()
                .set("x", format!("{left:.1}"))
                .set("y", format!("{top:.1}"))
                .set("width", INSET_PX)
                .set("height", INSET_PX),
        );
        let mut drawn = Group::new().set("clip-path", "url(#inset-clip)");
        for trace in &self.traces {
            drawn = drawn.add(trace_line(trace, &frame, 0.75, 2.0));
        }
        // A scale bar of a round length near a quarter of the inset.
        let bar_m = tick_step(h * 2.0 * 2.0).min(h);
        let bar_px = bar_m * frame.scale;
        let bar_y = top + INSET_PX - 14.0;
        let magnification = frame.scale / main.scale;
        let group = Group::new()
            .set("class", "inset")
            .add(
                Rectangle::new()
                    .set("x", format!("{left:.1}"))
                    .set("y", format!("{top:.1}"))
                    .set("width", INSET_PX)
                    .set("height", INSET_PX)
                    .set("fill", "white")
                    .set("stroke", "#555"),
            )
            .add(drawn)
            .add(line(
                (left + 10.0, bar_y),
                (left + 10.0 + bar_px, bar_y),
                "black",
                2.0,
            ))
            .add(text(
                format!("{:.0} mm", bar_m * 1000.0),
                left + 16.0 + bar_px,
                bar_y + 4.0,
                11.0,
                "start",
            ))
            .add(text(
                format!("{} (x{magnification:.0})", inset.caption),
                left + 6.0,
                top + 14.0,
                12.0,
                "start",
            ));
        doc.add(Definitions::new().add(clip)).add(marked).add(group)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A straight run along +x, then a quarter circle of radius 1 m to the left.
    fn turn(n: usize) -> Vec<(f64, f64)> {
        let straight = (0..n).map(|i| (i as f64 * 0.5 / n as f64, 0.0));
        let arc = (0..n).map(|i| {
            let a = i as f64 * std::f64::consts::FRAC_PI_2 / n as f64;
            (0.5 + a.sin(), 1.0 - a.cos())
        });
        straight.chain(arc).collect()
    }

    #[test]
    fn the_turn_entry_is_where_the_path_first_bends() {
        let (x, y) = turn_entry(&turn(500)).expect("a turn");
        assert!((x - 0.5).abs() < 0.1 && y.abs() < 0.01, "({x}, {y})");
        let straight: Vec<(f64, f64)> = (0..100).map(|i| (i as f64 * 0.01, 0.0)).collect();
        assert_eq!(turn_entry(&straight), None);
        assert_eq!(turn_entry(&[]), None);
    }

    #[test]
    fn ticks_are_round_metres_that_fit_the_axis() {
        assert_eq!(tick_step(2.4), 0.5);
        assert_eq!(tick_step(0.3), 0.05);
        let t: Vec<String> = ticks(-0.12, 1.1, 0.25)
            .map(|v| tick_label(v, 0.25))
            .collect();
        assert_eq!(t, ["0.00", "0.25", "0.50", "0.75", "1.00"]);
        assert_eq!(tick_label(-0.0, 0.1), "0.0");
        assert_eq!(tick_label(2.0, 1.0), "2");
    }

    #[test]
    fn the_figure_has_axes_a_legend_the_rear_on_top_and_the_inset() {
        let front = turn(400);
        let rear: Vec<(f64, f64)> = front.iter().map(|&(x, y)| (x - 0.01, y)).collect();
        let figure = PathFigure {
            title: "test".into(),
            traces: vec![
                Trace {
                    label: "front".into(),
                    colour: "blue",
                    points: front.clone(),
                    dashed: false,
                },
                Trace {
                    label: "rear".into(),
                    colour: "red",
                    points: rear,
                    dashed: true,
                },
            ],
            inset: turn_entry(&front).map(|centre| Inset {
                centre,
                half_side_m: 0.05,
                caption: "turn entry".into(),
            }),
        };
        let svg = figure.to_svg().to_string();
        // The writer puts a text's content on a line of its own.
        let has_text = |t: &str| {
            svg.contains(&format!(">\n{t}\n</text>")) || svg.contains(&format!(">{t}</text>"))
        };
        assert!(has_text("x (m)") && has_text("y (m)"), "axis labels: {svg}");
        assert!(
            has_text("0.2") && has_text("1.0"),
            "tick labels every 0.2 m: {svg}"
        );
        // The rear's line comes after the front's: drawn on top, dashed.
        let (blue, red) = (svg.find("stroke=\"blue\""), svg.rfind("stroke=\"red\""));
        assert!(blue < red, "front first, rear on top");
        assert!(svg.contains("stroke-dasharray=\"8 5\""), "the rear dashed");
        assert!(svg.contains("turn entry (x"), "the inset caption");
        assert!(svg.contains("clip-path=\"url(#inset-clip)\""));
        assert!(has_text("50 mm"), "the inset's scale bar: {svg}");
    }
}
