//! Heat maps as SVG: one value per cell of a grid of two parameters, coloured on a perceptual
//! scale (viridis' stops, low dark blue to high yellow), with each cell's value written in it
//! when the grid is small enough to read, the parameters' values on the axes and a colour
//! bar. `robot-agent sweep` draws one metric over two swept parameters with it.
//!
//! Pure: a [`HeatMap`] in, an SVG document out.

use svg::Document;
use svg::node::element::{Group, Rectangle, Text};

/// Width of the figure, px.
const WIDTH_PX: f64 = 800.0;
/// Margins around the grid, px: left (labels), right (colour bar), top (title), bottom.
const MARGIN_PX: (f64, f64, f64, f64) = (90.0, 110.0, 40.0, 60.0);
/// Largest cell side, px.
const CELL_MAX_PX: f64 = 80.0;
/// Cells narrower than this get no value written in them, px.
const LABEL_MIN_PX: f64 = 34.0;
/// Viridis at 0, 0.25, 0.5, 0.75 and 1.
const STOPS: [(f64, f64, f64); 5] = [
    (68.0, 1.0, 84.0),
    (59.0, 82.0, 139.0),
    (33.0, 145.0, 140.0),
    (94.0, 201.0, 98.0),
    (253.0, 231.0, 37.0),
];

/// A grid of values over two parameters.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HeatMap {
    /// The title above the grid.
    pub title: String,
    /// Name of the horizontal parameter.
    pub x_label: String,
    /// Name of the vertical parameter.
    pub y_label: String,
    /// Name of the value.
    pub value_label: String,
    /// The horizontal parameter's values, left to right.
    pub xs: Vec<f64>,
    /// The vertical parameter's values, bottom to top.
    pub ys: Vec<f64>,
    /// One value per cell, row by row from the bottom (`ys.len() * xs.len()`); `None`: no run.
    pub cells: Vec<Option<f64>>,
}

/// The colour of `t` in 0..=1 on the scale.
fn colour(t: f64) -> String {
    let t = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f64;
    let i = (t.floor() as usize).min(STOPS.len() - 2);
    let f = t - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let mix = |x: f64, y: f64| (x + (y - x) * f).round() as u8;
    format!("rgb({},{},{})", mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// A value as few digits as tell it apart.
fn label(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 100.0 || v.abs() < 0.01 {
        format!("{v:.2e}")
    } else {
        format!("{}", (v * 1000.0).round() / 1000.0)
    }
}

fn text(content: impl Into<String>, x: f64, y: f64, size: f64, anchor: &str) -> Text {
    Text::new(content.into())
        .set("x", x)
        .set("y", y)
        .set("font-family", "sans-serif")
        .set("font-size", size)
        .set("text-anchor", anchor)
}

impl HeatMap {
    /// The smallest and largest value of the cells, if any.
    pub fn range(&self) -> Option<(f64, f64)> {
        self.cells.iter().flatten().fold(None, |r, &v| match r {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
    }

    /// The figure.
    pub fn to_svg(&self) -> Document {
        let (left, right, top, bottom) = MARGIN_PX;
        let (nx, ny) = (self.xs.len().max(1), self.ys.len().max(1));
        let cell = ((WIDTH_PX - left - right) / nx as f64).min(CELL_MAX_PX);
        let (grid_w, grid_h) = (cell * nx as f64, cell * ny as f64);
        let height = top + grid_h + bottom;
        let (lo, hi) = self.range().unwrap_or((0.0, 1.0));
        let scale = |v: f64| if hi > lo { (v - lo) / (hi - lo) } else { 0.5 };
        let mut grid = Group::new();
        for (row, &_y) in self.ys.iter().enumerate() {
            for (col, &_x) in self.xs.iter().enumerate() {
                let (px, py) = (
                    left + col as f64 * cell,
                    top + grid_h - (row + 1) as f64 * cell,
                );
                let value = self.cells.get(row * nx + col).copied().flatten();
                let fill = value.map_or("rgb(230,230,230)".to_string(), |v| colour(scale(v)));
                grid = grid.add(
                    Rectangle::new()
                        .set("x", px)
                        .set("y", py)
                        .set("width", cell)
                        .set("height", cell)
                        .set("fill", fill)
                        .set("stroke", "white"),
                );
                if cell >= LABEL_MIN_PX {
                    let (content, dark) = match value {
                        Some(v) => (label(v), scale(v) > 0.6),
                        None => ("none".to_string(), true),
                    };
                    grid = grid.add(
                        text(
                            content,
                            px + cell / 2.0,
                            py + cell / 2.0 + 4.0,
                            11.0,
                            "middle",
                        )
                        .set("fill", if dark { "black" } else { "white" }),
                    );
                }
            }
        }
        let mut axes = Group::new();
        for (col, &x) in self.xs.iter().enumerate() {
            let px = left + (col as f64 + 0.5) * cell;
            axes = axes.add(text(label(x), px, top + grid_h + 16.0, 11.0, "middle"));
        }
        for (row, &y) in self.ys.iter().enumerate() {
            let py = top + grid_h - (row as f64 + 0.5) * cell + 4.0;
            axes = axes.add(text(label(y), left - 6.0, py, 11.0, "end"));
        }
        axes = axes
            .add(text(
                self.x_label.clone(),
                left + grid_w / 2.0,
                top + grid_h + 40.0,
                13.0,
                "middle",
            ))
            .add(text(self.y_label.clone(), 0.0, 0.0, 13.0, "middle").set(
                "transform",
                format!("translate(24,{}) rotate(-90)", top + grid_h / 2.0),
            ))
            .add(text(self.title.clone(), left, 24.0, 15.0, "start"));
        // The colour bar: ten steps from low (bottom) to high (top).
        let (bar_x, steps) = (left + grid_w + 24.0, 10);
        let step_h = grid_h / steps as f64;
        let mut bar = Group::new();
        for k in 0..steps {
            let t = (k as f64 + 0.5) / steps as f64;
            bar = bar.add(
                Rectangle::new()
                    .set("x", bar_x)
                    .set("y", top + grid_h - (k + 1) as f64 * step_h)
                    .set("width", 16.0)
                    .set("height", step_h + 0.5)
                    .set("fill", colour(t)),
            );
        }
        bar = bar
            .add(text(label(hi), bar_x + 20.0, top + 10.0, 11.0, "start"))
            .add(text(label(lo), bar_x + 20.0, top + grid_h, 11.0, "start"))
            .add(text(
                self.value_label.clone(),
                bar_x,
                top + grid_h + 40.0,
                11.0,
                "start",
            ));
        Document::new()
            .set("width", WIDTH_PX)
            .set("height", height)
            .set("viewBox", (0.0, 0.0, WIDTH_PX, height))
            .add(
                Rectangle::new()
                    .set("width", "100%")
                    .set("height", "100%")
                    .set("fill", "white"),
            )
            .add(grid)
            .add(axes)
            .add(bar)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scale_runs_from_dark_blue_to_yellow() {
        assert_eq!(colour(0.0), "rgb(68,1,84)");
        assert_eq!(colour(1.0), "rgb(253,231,37)");
        assert_eq!(colour(0.5), "rgb(33,145,140)");
        assert_eq!(colour(-3.0), colour(0.0));
    }

    #[test]
    fn every_cell_is_drawn_with_its_value() {
        let map = HeatMap {
            title: "t".into(),
            x_label: "kp".into(),
            y_label: "speed_m_s".into(),
            value_label: "rear_xtrack_max_m".into(),
            xs: vec![0.5, 1.0, 2.0],
            ys: vec![0.08, 0.2],
            cells: vec![
                Some(0.02),
                Some(0.01),
                None,
                Some(0.03),
                Some(0.015),
                Some(0.012),
            ],
        };
        assert_eq!(map.range(), Some((0.01, 0.03)));
        let svg = map.to_svg().to_string();
        // 6 cells, 10 colour-bar steps, the background.
        assert_eq!(svg.matches("<rect").count(), 6 + 10 + 1);
        for v in ["0.02", "0.03", "0.015", "none", "kp", "speed_m_s"] {
            assert!(svg.contains(&format!(">\n{v}\n</text>")), "{v} missing");
        }
    }
}
