//! The pictures of `streetcross eval-lights`: one-vs-rest precision-recall
//! curves (one line per class) and the confusion matrix as a labelled heat
//! map with counts. Same font and PNG encoding as `plot-trajectories`.

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::error::Result;
use super::plot::{draw_err, png_bytes, register_builtin_font};
use streetcross::eval::lights::{Lamp, LightsReport};

/// Size of the precision-recall picture.
pub const PR_WIDTH: u32 = 1000;
/// Height of the precision-recall picture.
pub const PR_HEIGHT: u32 = 750;

/// Side of one confusion cell, pixels.
pub const CELL: u32 = 120;
/// Room for the row labels on the left.
const ROW_LABELS: u32 = 150;
/// Room for the column labels above the grid.
const COLUMN_LABELS: u32 = 70;
/// Smallest confusion picture width (room for the title).
const MIN_WIDTH: u32 = 720;
/// Height of the title strip.
const TITLE_H: u32 = 44;
/// Margin around the grid and below it (the footnote).
const MARGIN: u32 = 40;

/// The colour of the cell of a class whose photos all land in it.
const FULL: RGBColor = RGBColor(30, 90, 220);
/// The outline of the red-read-as-green cell.
const DANGER: RGBColor = RGBColor(210, 30, 30);

/// A class's line colour: its own lamp colour where it has one.
fn class_color(name: &str, i: usize) -> RGBColor {
    match Lamp::from_name(name) {
        Some(Lamp::Red) => RGBColor(210, 40, 40),
        Some(Lamp::Yellow) => RGBColor(225, 160, 0),
        Some(Lamp::Green) => RGBColor(0, 150, 70),
        None => [
            RGBColor(110, 110, 110),
            RGBColor(30, 90, 220),
            RGBColor(140, 60, 170),
        ][i % 3],
    }
}

/// The step line of a curve, whose area is its average precision: on
/// recall `(R_{n-1}, R_n]` the precision is `P_n`, from recall 0.
fn steps(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut line = Vec::with_capacity(2 * points.len());
    let mut last_recall = 0.0;
    for &(recall, precision) in points {
        line.push((last_recall, precision));
        line.push((recall, precision));
        last_recall = recall;
    }
    line
}

/// One line per class with a curve, labelled with its average precision.
pub fn pr_curves_png(report: &LightsReport, title: &str) -> Result<Vec<u8>> {
    register_builtin_font()?;
    let (w, h) = (PR_WIDTH, PR_HEIGHT);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let (top, body) = root.split_vertically(TITLE_H);
        let style = ("sans-serif", 22)
            .into_font()
            .color(&BLACK)
            .pos(Pos::new(HPos::Center, VPos::Center));
        top.draw_text(
            &format!("Precision-recall, one class vs the rest: {title}"),
            &style,
            (w as i32 / 2, TITLE_H as i32 / 2),
        )
        .map_err(draw_err)?;
        let mut chart = ChartBuilder::on(&body)
            .margin(20)
            .x_label_area_size(50)
            .y_label_area_size(64)
            .build_cartesian_2d(0.0..1.0f64, 0.0..1.02f64)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc("recall")
            .y_desc("precision")
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .light_line_style(RGBColor(242, 242, 242))
            .bold_line_style(RGBColor(210, 210, 210))
            .draw()
            .map_err(draw_err)?;
        let n = report.pr_curves.len() as u32;
        for (i, curve) in report.pr_curves.iter().enumerate() {
            let color = class_color(&curve.class, i);
            // Earlier lines wider, so a line under a later one still shows.
            let width = 3 + 2 * (n - 1 - i as u32);
            let points: Vec<(f64, f64)> = curve
                .points
                .iter()
                .map(|p| (p.recall, p.precision))
                .collect();
            chart
                .draw_series(LineSeries::new(steps(&points), color.stroke_width(width)))
                .map_err(draw_err)?
                .label(format!(
                    "{} (AP {:.3}, {} photos)",
                    curve.class,
                    curve.average_precision,
                    report.class(&curve.class).map_or(0, |c| c.support)
                ))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerLeft)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .label_font(("sans-serif", 17))
            .draw()
            .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    png_bytes(&buf, w, h)
}

/// Size of the confusion picture for `n` classes.
pub fn confusion_size(n: u32) -> (u32, u32) {
    let grid = n * CELL;
    (
        (ROW_LABELS + grid + MARGIN).max(MIN_WIDTH),
        TITLE_H + COLUMN_LABELS + grid + 2 * MARGIN,
    )
}

/// White for a share of 0 to [`FULL`] for 1.
fn heat(share: f64) -> RGBColor {
    let s = share.clamp(0.0, 1.0);
    let mix = |full: u8| (255.0 - (255.0 - f64::from(full)) * s).round() as u8;
    RGBColor(mix(FULL.0), mix(FULL.1), mix(FULL.2))
}

/// The confusion matrix: rows the true class, columns the predicted one,
/// each cell its count and its share of the row, shaded by that share; the
/// red-read-as-green cell is outlined.
pub fn confusion_png(report: &LightsReport, title: &str) -> Result<Vec<u8>> {
    register_builtin_font()?;
    let n = report.classes.len() as u32;
    let (w, h) = confusion_size(n);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let center = Pos::new(HPos::Center, VPos::Center);
        let title_style = ("sans-serif", 20).into_font().color(&BLACK).pos(center);
        root.draw_text(
            &format!("Confusion: {title}"),
            &title_style,
            (w as i32 / 2, TITLE_H as i32 / 2),
        )
        .map_err(draw_err)?;
        let grid = (n * CELL) as i32;
        let x0 = (ROW_LABELS + (w - ROW_LABELS - MARGIN - n * CELL) / 2) as i32;
        let y0 = (TITLE_H + COLUMN_LABELS) as i32;
        let label = ("sans-serif", 18).into_font().color(&BLACK).pos(center);
        let axis = ("sans-serif", 16)
            .into_font()
            .color(&RGBColor(70, 70, 70))
            .pos(center);
        root.draw_text("predicted", &axis, (x0 + grid / 2, y0 - 52))
            .map_err(draw_err)?;
        let right = Pos::new(HPos::Right, VPos::Center);
        root.draw_text(
            "true",
            &("sans-serif", 16)
                .into_font()
                .color(&RGBColor(70, 70, 70))
                .pos(right),
            (x0 - 12, y0 - 22),
        )
        .map_err(draw_err)?;
        let cell = CELL as i32;
        for (i, class) in report.classes.iter().enumerate() {
            let i = i as i32;
            root.draw_text(class, &label, (x0 + i * cell + cell / 2, y0 - 22))
                .map_err(draw_err)?;
            root.draw_text(
                class,
                &("sans-serif", 18).into_font().color(&BLACK).pos(right),
                (x0 - 12, y0 + i * cell + cell / 2),
            )
            .map_err(draw_err)?;
        }
        let red = report.classes.iter().position(|c| c == Lamp::Red.name());
        let green = report.classes.iter().position(|c| c == Lamp::Green.name());
        for (t, row) in report.confusion.iter().enumerate() {
            let total: usize = row.iter().sum();
            for (p, &count) in row.iter().enumerate() {
                let share = if total > 0 {
                    count as f64 / total as f64
                } else {
                    0.0
                };
                let (cx, cy) = (x0 + p as i32 * cell, y0 + t as i32 * cell);
                root.draw(&Rectangle::new(
                    [(cx, cy), (cx + cell, cy + cell)],
                    heat(share).filled(),
                ))
                .map_err(draw_err)?;
                root.draw(&Rectangle::new(
                    [(cx, cy), (cx + cell, cy + cell)],
                    RGBColor(200, 200, 200).stroke_width(1),
                ))
                .map_err(draw_err)?;
                let ink = if share > 0.55 { WHITE } else { BLACK };
                let big = ("sans-serif", 26).into_font().color(&ink).pos(center);
                let small = ("sans-serif", 15).into_font().color(&ink).pos(center);
                root.draw_text(
                    &count.to_string(),
                    &big,
                    (cx + cell / 2, cy + cell / 2 - 10),
                )
                .map_err(draw_err)?;
                if total > 0 {
                    root.draw_text(
                        &format!("{:.1} %", 100.0 * share),
                        &small,
                        (cx + cell / 2, cy + cell / 2 + 20),
                    )
                    .map_err(draw_err)?;
                }
                if Some(t) == red && Some(p) == green {
                    root.draw(&Rectangle::new(
                        [(cx + 2, cy + 2), (cx + cell - 2, cy + cell - 2)],
                        DANGER.stroke_width(4),
                    ))
                    .map_err(draw_err)?;
                }
            }
        }
        let note = ("sans-serif", 15)
            .into_font()
            .color(&RGBColor(70, 70, 70))
            .pos(center);
        let text = match (red, green) {
            (Some(_), Some(_)) => format!(
                "shade: share of the row; red outline: red read as green ({} of {})",
                report.red_as_green, report.red_photos
            ),
            _ => "shade: share of the row".to_string(),
        };
        root.draw_text(
            &text,
            &note,
            (w as i32 / 2, y0 + grid + MARGIN as i32 / 2 + 4),
        )
        .map_err(draw_err)?;
        root.present().map_err(draw_err)?;
    }
    png_bytes(&buf, w, h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_enclose_the_average_precision() {
        // Points (recall, precision): AP = 0.5 * 1 + 0.5 * 0.5 = 0.75.
        let line = steps(&[(0.5, 1.0), (1.0, 0.5)]);
        assert_eq!(line, [(0.0, 1.0), (0.5, 1.0), (0.5, 0.5), (1.0, 0.5)]);
        let area: f64 = line.chunks(2).map(|s| (s[1].0 - s[0].0) * s[0].1).sum();
        assert!((area - 0.75).abs() < 1e-12);
    }

    #[test]
    fn heat_runs_from_white_to_full() {
        assert_eq!(heat(0.0), WHITE);
        assert_eq!(heat(1.0), FULL);
    }
}
