//! Line plots of the studies' tables (ΔMPJPE against σ, one line per row) as PNG, drawn with
//! plotters' bitmap backend and a bundled subset of DejaVu Sans (`data/fonts`, its licence
//! beside it) so no system font is needed.

use plotters::prelude::*;

use crate::preview::RgbImage;

static FONT: &[u8] = include_bytes!("../../data/fonts/DejaVuSans-subset.ttf");

/// One line: its legend and its (x, y) points.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend.
    pub name: String,
    /// Points, in x order.
    pub points: Vec<(f64, f64)>,
}

fn register() -> Result<(), String> {
    static ONCE: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    ONCE.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).map_err(|_| "the bundled font does not load".to_string())
    })
    .clone()
}

/// The lines on labelled axes with a legend and a y = 0 reference line, `width`×`height` px.
pub fn line_plot(series: &[Series], title: &str, x_label: &str, y_label: &str, width: u32, height: u32) -> Result<RgbImage, String> {
    register()?;
    let pts = || series.iter().flat_map(|s| s.points.iter()).filter(|p| p.0.is_finite() && p.1.is_finite());
    if pts().next().is_none() {
        return Err("nothing to plot".into());
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, 0.0f64, 0.0f64);
    for &(x, y) in pts() {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    let (dx, dy) = ((x1 - x0).max(1e-9) * 0.05, (y1 - y0).max(1e-9) * 0.08);
    let mut buf = vec![255u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        let e = |e: DrawingAreaErrorKind<_>| e.to_string();
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(x0 - dx..x1 + dx, y0 - dy..y1 + dy)
            .map_err(e)?;
        chart.configure_mesh().x_desc(x_label).y_desc(y_label).label_style(("sans-serif", 13)).draw().map_err(e)?;
        chart.draw_series(LineSeries::new([(x0 - dx, 0.0), (x1 + dx, 0.0)], BLACK.mix(0.4))).map_err(e)?;
        for (k, s) in series.iter().enumerate() {
            let c = Palette99::pick(k).to_rgba();
            let line: Vec<(f64, f64)> = s.points.iter().copied().filter(|p| p.0.is_finite() && p.1.is_finite()).collect();
            chart
                .draw_series(LineSeries::new(line.clone(), c.stroke_width(2)))
                .map_err(e)?
                .label(s.name.as_str())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(2)));
            chart.draw_series(line.iter().map(|&p| Circle::new(p, 3, c.filled()))).map_err(e)?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.3))
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::LowerLeft)
            .draw()
            .map_err(e)?;
        root.present().map_err(e)?;
    }
    Ok(RgbImage { width: width as usize, height: height as usize, data: buf })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plot has the size asked for, is not blank, and draws each line in its own colour;
    /// nothing to plot is an error.
    #[test]
    fn a_plot_draws_its_lines() {
        let s = vec![
            Series { name: "a".into(), points: vec![(0.16, -1.0), (0.32, -5.0)] },
            Series { name: "b".into(), points: vec![(0.16, 3.0), (0.32, -1.0)] },
        ];
        let img = line_plot(&s, "ΔMPJPE against σ", "σ", "ΔMPJPE (mm)", 640, 400).unwrap();
        assert_eq!((img.width, img.height, img.data.len()), (640, 400, 640 * 400 * 3));
        let colours: std::collections::HashSet<[u8; 3]> = img.data.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        for k in 0..2 {
            let c = Palette99::pick(k).to_rgba();
            assert!(colours.contains(&[c.0, c.1, c.2]), "line {k} is not drawn");
        }
        assert!(img.to_png().unwrap().starts_with(&[0x89, b'P', b'N', b'G']));
        assert!(line_plot(&[], "t", "x", "y", 100, 100).is_err());
        let nan = [Series { name: "n".into(), points: vec![(f64::NAN, 1.0)] }];
        assert!(line_plot(&nan, "t", "x", "y", 100, 100).is_err());
    }
}
