//! The plot of a grid of cells: mIoU_b, mIoU_n and mIoU against shots, one line per
//! method through its means over seeds, with error bars of one standard deviation where it
//! has several, as an SVG of three panels with a legend below them.

use std::fmt::Write as _;

use super::cells::{Cell, Spread, methods_of, seeds_of};
use crate::eval::metrics::Scores;

/// One of the plotted scores.
type Measure = fn(&Scores) -> f64;

/// The side of a panel, pixels.
const PANEL: f64 = 300.0;
/// The space around and between panels, pixels.
const MARGIN: f64 = 40.0;
/// The colours of the methods' lines, in method order (repeated past the last).
const COLOURS: [&str; 11] = [
    "#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf", "#000000",
];

/// The colour of the `k`-th method.
fn colour(k: usize) -> &'static str {
    COLOURS[k % COLOURS.len()]
}

/// The three measures against shots, one line per method, as an SVG of three panels.
pub fn plot_svg(cells: &[Cell], shots: &[usize]) -> String {
    let methods = methods_of(cells);
    let width = 3.0 * (PANEL + MARGIN) + MARGIN;
    let height = PANEL + 2.0 * MARGIN + 16.0 * methods.len() as f64;
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width}\" height=\"{height}\" font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    let axis = ShotAxis::of(shots);
    let measures: [(&str, Measure); 3] = [
        ("mIoU_b", |s| s.miou_base),
        ("mIoU_n", |s| s.miou_novel),
        ("mIoU", |s| s.miou),
    ];
    for (p, (title, value)) in measures.iter().enumerate() {
        let panel = Panel {
            x0: MARGIN + p as f64 * (PANEL + MARGIN),
            axis: &axis,
        };
        panel.frame(&mut svg, title);
        for (k, m) in methods.iter().enumerate() {
            panel.line(&mut svg, cells, m, colour(k), *value);
        }
    }
    for (k, m) in methods.iter().enumerate() {
        legend_entry(&mut svg, k, m);
    }
    svg.push_str("</svg>\n");
    svg
}

/// The shot counts on a log axis across a panel, as the paper spaces 10, 20, 50, 100.
struct ShotAxis<'a> {
    /// The shot counts, increasing.
    shots: &'a [usize],
    /// The logarithm of the fewest shots.
    lo: f64,
    /// The logarithm of the most shots.
    hi: f64,
}

impl<'a> ShotAxis<'a> {
    /// The axis from the first to the last of `shots` (at least 1 to 2).
    fn of(shots: &'a [usize]) -> Self {
        Self {
            shots,
            lo: ((*shots.first().unwrap_or(&1)).max(1) as f64).ln(),
            hi: ((*shots.last().unwrap_or(&1)).max(2) as f64).ln(),
        }
    }

    /// The distance of `s` shots from a panel's left edge.
    fn x(&self, s: usize) -> f64 {
        let span = (self.hi - self.lo).max(1e-9);
        ((s.max(1) as f64).ln() - self.lo) / span * PANEL
    }
}

/// One panel of the plot: a measure against shots.
struct Panel<'a> {
    /// The panel's left edge.
    x0: f64,
    /// Its shot axis.
    axis: &'a ShotAxis<'a>,
}

impl Panel<'_> {
    /// The panel's frame, titled `title`: its border, the grid lines and labels of the
    /// score axis (0 to 100), the labels of the shot axis.
    fn frame(&self, svg: &mut String, title: &str) {
        let (x0, y0) = (self.x0, MARGIN);
        let _ = writeln!(
            svg,
            "<rect x=\"{x0}\" y=\"{y0}\" width=\"{PANEL}\" height=\"{PANEL}\" fill=\"none\" stroke=\"#888\"/>\n<text x=\"{}\" y=\"{}\" text-anchor=\"middle\" font-size=\"13\">{title} (%) against shots</text>",
            x0 + PANEL / 2.0,
            y0 - 10.0
        );
        for tick in [0, 20, 40, 60, 80, 100] {
            let y = y_of(f64::from(tick));
            let _ = writeln!(
                svg,
                "<line x1=\"{x0}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"#eee\"/><text x=\"{}\" y=\"{}\" text-anchor=\"end\">{tick}</text>",
                x0 + PANEL,
                x0 - 4.0,
                y + 4.0
            );
        }
        for &s in self.axis.shots {
            let x = x0 + self.axis.x(s);
            let _ = writeln!(
                svg,
                "<text x=\"{x}\" y=\"{}\" text-anchor=\"middle\">{s}</text>",
                y0 + PANEL + 14.0
            );
        }
    }

    /// The line of `method`'s mean `value` in `colour`, through the shot counts it has cells
    /// at, with a dot at each and an error bar of one standard deviation where there are
    /// several seeds.
    fn line(&self, svg: &mut String, cells: &[Cell], method: &str, colour: &str, value: Measure) {
        let x0 = self.x0;
        let spreads: Vec<(f64, Spread)> = self
            .axis
            .shots
            .iter()
            .filter_map(|&s| {
                Spread::over(&seeds_of(cells, method, s), value).map(|v| (x0 + self.axis.x(s), v))
            })
            .collect();
        let points: Vec<String> = spreads
            .iter()
            .map(|(x, v)| format!("{x:.1},{:.1}", y_of(v.mean)))
            .collect();
        let _ = writeln!(
            svg,
            "<polyline points=\"{}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"2\"/>",
            points.join(" ")
        );
        for (x, v) in &spreads {
            let y = y_of(v.mean);
            let _ = writeln!(
                svg,
                "<circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"3\" fill=\"{colour}\"/>"
            );
            if v.seeds > 1 {
                let (lo, hi) = (y_of(v.mean - v.std), y_of(v.mean + v.std));
                let _ = writeln!(
                    svg,
                    "<path class=\"error-bar\" d=\"M{x:.1},{lo:.1}V{hi:.1}M{:.1},{lo:.1}h8M{:.1},{hi:.1}h8\" stroke=\"{colour}\" fill=\"none\"/>",
                    x - 4.0,
                    x - 4.0
                );
            }
        }
    }
}

/// The height in the plot of a score (0 to 100, clamped) on a panel's score axis.
fn y_of(score: f64) -> f64 {
    MARGIN + PANEL * (1.0 - score.clamp(0.0, 100.0) / 100.0)
}

/// The legend entry of the `k`-th method, below the panels.
fn legend_entry(svg: &mut String, k: usize, method: &str) {
    let y = PANEL + 2.0 * MARGIN + 16.0 * k as f64;
    let _ = writeln!(
        svg,
        "<line x1=\"{MARGIN}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"{}\" stroke-width=\"2\"/><text x=\"{}\" y=\"{y}\">{method}</text>",
        y - 4.0,
        MARGIN + 20.0,
        y - 4.0,
        colour(k),
        MARGIN + 26.0
    );
}
