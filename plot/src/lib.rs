//! The reports' pictures as PNG, drawn by `plotters` with an embedded font
//! (DejaVu Sans, `fonts/LICENSE-DejaVu.txt`), so no system font or
//! fontconfig is needed: log-log line plots with a legend ([`Plot`]), a
//! labelled row of image tiles ([`Gallery`]) and scatter plots side by side
//! on shared linear axes ([`Scatter`]). Used by the daemon's reports
//! and the simulator's render report, with [`machine`], the machine the
//! figures were measured on.

pub mod bench;
pub mod machine;

use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::coord::ranged1d::KeyPointHint;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

/// The embedded font, registered with plotters under [`FAMILY`].
const FONT_TTF: &[u8] = include_bytes!("../fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

/// Colours of successive series (matplotlib's tab10 order).
pub const PALETTE: [[u8; 3]; 6] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
];

/// Largest picture side in pixels: bounds the buffer a caller can ask for.
pub const MAX_SIDE_PX: u32 = 8192;

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("the embedded font does not parse")]
    Font,
    #[error("drawing: {0}")]
    Draw(String),
    #[error("{what} is {value} px, the limit is {limit} px")]
    TooLarge {
        what: &'static str,
        value: u64,
        limit: u32,
    },
    #[error("tile {index} ({label}): {len} bytes for {width}x{height} RGB")]
    TileSize {
        index: usize,
        label: String,
        len: usize,
        width: u32,
        height: u32,
    },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Png {
        path: PathBuf,
        source: png::EncodingError,
    },
}

fn draw_err<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> PlotError {
    PlotError::Draw(e.to_string())
}

fn register_font() -> Result<(), PlotError> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT_TTF)
            .map_err(|_| PlotError::Font);
    });
    result
}

/// An 8-bit RGB picture, rows top to bottom.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

impl RgbImage {
    fn filled(width: u32, height: u32, colour: [u8; 3]) -> Result<Self, PlotError> {
        for (what, value) in [("width", width), ("height", height)] {
            if value == 0 || value > MAX_SIDE_PX {
                return Err(PlotError::TooLarge {
                    what,
                    value: value.into(),
                    limit: MAX_SIDE_PX,
                });
            }
        }
        let n = width as usize * height as usize;
        Ok(Self {
            width,
            height,
            rgb: colour.repeat(n),
        })
    }

    /// Encodes the picture as an 8-bit RGB PNG at `path`.
    pub fn write_png(&self, path: &Path) -> Result<(), PlotError> {
        let io = |source| PlotError::Io {
            path: path.to_path_buf(),
            source,
        };
        let enc_err = |source| PlotError::Png {
            path: path.to_path_buf(),
            source,
        };
        let file = std::fs::File::create(path).map_err(io)?;
        let mut enc = png::Encoder::new(BufWriter::new(file), self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(enc_err)?;
        w.write_image_data(&self.rgb).map_err(enc_err)?;
        w.finish().map_err(enc_err)
    }
}

/// One line of a plot: points joined in order, each marked.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// Where the legend sits inside the axes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum LegendAt {
    #[default]
    UpperRight,
    UpperLeft,
    LowerRight,
    LowerLeft,
}

impl LegendAt {
    fn position(self) -> SeriesLabelPosition {
        match self {
            Self::UpperRight => SeriesLabelPosition::UpperRight,
            Self::UpperLeft => SeriesLabelPosition::UpperLeft,
            Self::LowerRight => SeriesLabelPosition::LowerRight,
            Self::LowerLeft => SeriesLabelPosition::LowerLeft,
        }
    }
}

/// The series legend, boxed, at `at`.
fn draw_legend<'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
    at: LegendAt,
) -> Result<(), PlotError> {
    chart
        .configure_series_labels()
        .position(at.position())
        .label_font((FAMILY, 15))
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(160, 160, 160))
        .draw()
        .map_err(draw_err)
}

/// A white [`PLOT_SIZE_PX`] picture with `draw` drawn on it.
fn render_with(
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), PlotError>,
) -> Result<RgbImage, PlotError> {
    register_font()?;
    let mut img = RgbImage::filled(PLOT_SIZE_PX.0, PLOT_SIZE_PX.1, [255; 3])?;
    {
        let root = BitMapBackend::with_buffer(&mut img.rgb, PLOT_SIZE_PX).into_drawing_area();
        draw(&root)?;
        root.present().map_err(draw_err)?;
    }
    Ok(img)
}

/// A line plot on log10 axes. Ticks sit on whole decades, labelled with
/// their value (`0.01`, `1`, `1000`; `10⁻⁵` beyond four places), with
/// light grid lines at 2..9 times each decade. Points that are not finite
/// and positive cannot be drawn on a log axis and are left out.
#[derive(Debug, Clone)]
pub struct Plot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub legend_at: LegendAt,
}

/// Plot size in pixels.
pub const PLOT_SIZE_PX: (u32, u32) = (800, 520);

impl Plot {
    /// Draws the plot into a [`PLOT_SIZE_PX`] picture.
    pub fn render(&self) -> Result<RgbImage, PlotError> {
        render_with(|root| self.draw(root))
    }

    /// Draws the plot and writes it as PNG.
    pub fn write_png(&self, path: &Path) -> Result<(), PlotError> {
        self.render()?.write_png(path)
    }

    fn drawable(&self) -> impl Iterator<Item = (usize, Vec<(f64, f64)>)> + '_ {
        self.series.iter().enumerate().map(|(i, s)| {
            let pts = s
                .points
                .iter()
                .filter(|(x, y)| x.is_finite() && y.is_finite() && *x > 0.0 && *y > 0.0)
                .map(|(x, y)| (x.log10(), y.log10()))
                .collect();
            (i, pts)
        })
    }

    fn draw(&self, root: &DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), PlotError> {
        let all: Vec<(f64, f64)> = self.drawable().flat_map(|(_, p)| p).collect();
        let (x0, x1) = decade_range(all.iter().map(|p| p.0));
        let (y0, y1) = decade_range(all.iter().map(|p| p.1));
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, (FAMILY, 20))
            .margin(14)
            .x_label_area_size(48)
            .y_label_area_size(72)
            .build_cartesian_2d(log_axis(x0, x1), log_axis(y0, y1))
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, 16))
            .x_label_formatter(&|v| decade_label(*v))
            .y_label_formatter(&|v| decade_label(*v))
            .bold_line_style(RGBColor(200, 200, 200))
            .light_line_style(RGBColor(236, 236, 236))
            .draw()
            .map_err(draw_err)?;
        for (i, pts) in self.drawable() {
            let [r, g, b] = PALETTE[i % PALETTE.len()];
            let colour = RGBColor(r, g, b);
            let line = colour.stroke_width(2);
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), line))
                .map_err(draw_err)?
                .label(&self.series[i].name)
                .legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(-10, 0), (10, 0)], line)
                        + Circle::new((0, 0), 4, colour.filled())
                });
            chart
                .draw_series(pts.iter().map(|p| Circle::new(*p, 4, colour.filled())))
                .map_err(draw_err)?;
        }
        draw_legend(&mut chart, self.legend_at)
    }
}

/// Whole decades (log10) enclosing `values`, at least one decade wide;
/// `(0, 1)` when there is nothing to draw.
fn decade_range(values: impl Iterator<Item = f64>) -> (i32, i32) {
    let (lo, hi) = values.fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo > hi {
        return (0, 1);
    }
    // Values are log10 of finite positive f64s: within about -324..309.
    let (lo, hi) = (lo.floor() as i32, hi.ceil() as i32);
    (lo, hi.max(lo + 1))
}

/// A log10 axis from decade `lo` to decade `hi`, in log10 units: bold
/// ticks on decades, light lines at 2..9 times each. Its own `Ranged` so
/// the ticks are exactly these (plotters' own log axis picks its own).
struct DecadeAxis {
    linear: RangedCoordf64,
    decades: Vec<f64>,
    minor: Vec<f64>,
}

fn log_axis(lo: i32, hi: i32) -> DecadeAxis {
    DecadeAxis {
        linear: (f64::from(lo)..f64::from(hi)).into(),
        decades: (lo..=hi).map(f64::from).collect(),
        minor: (lo..hi)
            .flat_map(|d| (2..10).map(move |k| f64::from(d) + f64::from(k).log10()))
            .collect(),
    }
}

impl Ranged for DecadeAxis {
    type FormatOption = plotters::coord::ranged1d::DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.linear.map(value, limit)
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            self.minor.clone()
        } else {
            self.decades.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.linear.range()
    }
}

/// Three significant figures, without exponents for everyday magnitudes.
pub fn sig3(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 1000.0 {
        format!("{v:.0}")
    } else if a >= 0.001 {
        let decimals = (2 - a.log10().floor() as i32).max(0) as usize;
        format!("{v:.decimals$}")
    } else {
        format!("{v:.2e}")
    }
}

/// The label of the tick at log10 value `t`: the decade's value written out
/// (`0.001`, `1`, `10000`), or `10⁻⁵` / `10⁵` beyond four places.
pub fn decade_label(t: f64) -> String {
    let k = t.round() as i64;
    match k {
        0..=4 => format!("1{}", "0".repeat(k as usize)),
        -4..=-1 => format!("0.{}1", "0".repeat((-k - 1) as usize)),
        _ => format!("10{}", superscript(k)),
    }
}

fn superscript(k: i64) -> String {
    k.to_string()
        .chars()
        .map(|c| match c {
            '-' => '⁻',
            '0' => '⁰',
            '1' => '¹',
            '2' => '²',
            '3' => '³',
            '4' => '⁴',
            '5' => '⁵',
            '6' => '⁶',
            '7' => '⁷',
            '8' => '⁸',
            _ => '⁹',
        })
        .collect()
}

/// One picture of a [`Gallery`]: RGB8 rows and a caption.
#[derive(Debug, Clone)]
pub struct Tile {
    pub label: String,
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// Image tiles side by side on a dark ground, each captioned below.
#[derive(Debug, Clone)]
pub struct Gallery {
    pub tiles: Vec<Tile>,
}

const GAP_PX: u32 = 6;
const CAPTION_PX: u32 = 26;

impl Gallery {
    pub fn render(&self) -> Result<RgbImage, PlotError> {
        register_font()?;
        for (index, t) in self.tiles.iter().enumerate() {
            if t.rgb.len() as u64 != u64::from(t.width) * u64::from(t.height) * 3 {
                return Err(PlotError::TileSize {
                    index,
                    label: t.label.clone(),
                    len: t.rgb.len(),
                    width: t.width,
                    height: t.height,
                });
            }
        }
        let width: u64 = self
            .tiles
            .iter()
            .map(|t| u64::from(t.width) + u64::from(GAP_PX))
            .sum::<u64>()
            + u64::from(GAP_PX);
        let tallest = self.tiles.iter().map(|t| t.height).max().unwrap_or(0);
        let height = u64::from(tallest) + u64::from(2 * GAP_PX + CAPTION_PX);
        let side = |what, v: u64| {
            u32::try_from(v)
                .ok()
                .filter(|v| *v <= MAX_SIDE_PX)
                .ok_or(PlotError::TooLarge {
                    what,
                    value: v,
                    limit: MAX_SIDE_PX,
                })
        };
        let (w, h) = (
            side("gallery width", width)?,
            side("gallery height", height)?,
        );
        let mut img = RgbImage::filled(w, h, [40, 40, 40])?;
        {
            let mut backend = BitMapBackend::with_buffer(&mut img.rgb, (w, h));
            let mut x = GAP_PX;
            for t in &self.tiles {
                backend
                    .blit_bitmap((x as i32, GAP_PX as i32), (t.width, t.height), &t.rgb)
                    .map_err(|e| PlotError::Draw(e.to_string()))?;
                x += t.width + GAP_PX;
            }
            let root = backend.into_drawing_area();
            let style = TextStyle::from((FAMILY, 15).into_font())
                .color(&RGBColor(235, 235, 235))
                .pos(plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Center,
                    plotters::style::text_anchor::VPos::Top,
                ));
            let mut x = GAP_PX;
            for t in &self.tiles {
                let centre = (x + t.width / 2) as i32;
                root.draw(&Text::new(
                    t.label.as_str(),
                    (centre, (tallest + GAP_PX + 5) as i32),
                    style.clone(),
                ))
                .map_err(draw_err)?;
                x += t.width + GAP_PX;
            }
            root.present().map_err(draw_err)?;
        }
        Ok(img)
    }

    pub fn write_png(&self, path: &Path) -> Result<(), PlotError> {
        self.render()?.write_png(path)
    }
}

/// A linear tick's label: up to three decimals, trailing zeros dropped
/// (`20`, `-12.5`).
fn linear_label(v: f64) -> String {
    let t = format!("{v:.3}");
    let t = t.trim_end_matches('0').trim_end_matches('.');
    if t == "-0" { "0".into() } else { t.into() }
}

/// One panel of a [`Scatter`]: a title and its point sets, each drawn as
/// filled dots in its palette colour and named in the panel's legend.
#[derive(Debug, Clone)]
pub struct ScatterPanel {
    pub title: String,
    pub series: Vec<Series>,
}

/// Scatter plots side by side on the same linear axes, e.g. one layout
/// two ways. Series take the [`PALETTE`] colours in order (repeating past
/// six); points that are not finite are left out.
#[derive(Debug, Clone)]
pub struct Scatter {
    pub x_label: String,
    pub y_label: String,
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
    pub panels: Vec<ScatterPanel>,
}

/// One scatter panel's size in pixels.
pub const SCATTER_PANEL_PX: (u32, u32) = (640, 420);

impl Scatter {
    pub fn render(&self) -> Result<RgbImage, PlotError> {
        register_font()?;
        let n = u32::try_from(self.panels.len().max(1)).unwrap_or(u32::MAX);
        let width = u64::from(SCATTER_PANEL_PX.0) * u64::from(n);
        let w = u32::try_from(width)
            .ok()
            .filter(|w| *w <= MAX_SIDE_PX)
            .ok_or(PlotError::TooLarge {
                what: "scatter width",
                value: width,
                limit: MAX_SIDE_PX,
            })?;
        let h = SCATTER_PANEL_PX.1;
        let mut img = RgbImage::filled(w, h, [255; 3])?;
        {
            let root = BitMapBackend::with_buffer(&mut img.rgb, (w, h)).into_drawing_area();
            let areas = root.split_evenly((1, n as usize));
            for (panel, area) in self.panels.iter().zip(&areas) {
                self.draw_panel(panel, area)?;
            }
            root.present().map_err(draw_err)?;
        }
        Ok(img)
    }

    pub fn write_png(&self, path: &Path) -> Result<(), PlotError> {
        self.render()?.write_png(path)
    }

    fn draw_panel(
        &self,
        panel: &ScatterPanel,
        area: &DrawingArea<BitMapBackend<'_>, Shift>,
    ) -> Result<(), PlotError> {
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, (FAMILY, 18))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(56)
            .build_cartesian_2d(
                self.x_range.0..self.x_range.1,
                self.y_range.0..self.y_range.1,
            )
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style((FAMILY, 14))
            .axis_desc_style((FAMILY, 15))
            .x_label_formatter(&|v| linear_label(*v))
            .y_label_formatter(&|v| linear_label(*v))
            .bold_line_style(RGBColor(215, 215, 215))
            .light_line_style(RGBColor(242, 242, 242))
            .draw()
            .map_err(draw_err)?;
        for (i, s) in panel.series.iter().enumerate() {
            let [r, g, b] = PALETTE[i % PALETTE.len()];
            let colour = RGBColor(r, g, b);
            let pts = s
                .points
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite());
            chart
                .draw_series(pts.map(|p| Circle::new(p, 6, colour.filled())))
                .map_err(draw_err)?
                .label(&s.name)
                .legend(move |(x, y)| Circle::new((x, y), 6, colour.filled()));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FAMILY, 14))
            .background_style(WHITE.mix(0.9))
            .border_style(RGBColor(160, 160, 160))
            .draw()
            .map_err(draw_err)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        (info.width, info.height, buf)
    }

    #[test]
    fn decades_are_labelled_with_their_values_not_exponents() {
        let labels: Vec<String> = (-6..=6).map(|k| decade_label(f64::from(k))).collect();
        assert_eq!(
            labels,
            [
                "10⁻⁶", "10⁻⁵", "0.0001", "0.001", "0.01", "0.1", "1", "10", "100", "1000",
                "10000", "10⁵", "10⁶"
            ]
        );
    }

    #[test]
    fn the_axis_range_covers_whole_decades_and_is_never_empty() {
        assert_eq!(decade_range([-1.3, 0.2].into_iter()), (-2, 1));
        assert_eq!(decade_range([2.0, 2.0].into_iter()), (2, 3));
        assert_eq!(decade_range(std::iter::empty()), (0, 1));
    }

    #[test]
    fn a_plot_is_a_png_with_series_colours_text_and_a_legend() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.png");
        let plot = Plot {
            title: "test".into(),
            x_label: "ms".into(),
            y_label: "error".into(),
            series: vec![
                Series {
                    name: "a".into(),
                    points: vec![(1.0, 0.1), (10.0, 0.01)],
                },
                Series {
                    name: "b".into(),
                    // A zero cannot sit on a log axis: left out, not a panic.
                    points: vec![(2.0, 0.5), (0.0, 1.0), (f64::NAN, 1.0)],
                },
            ],
            legend_at: LegendAt::default(),
        };
        plot.write_png(&path).unwrap();
        let (w, h, px) = decode(&path);
        assert_eq!((w, h), PLOT_SIZE_PX);
        let count = |c: [u8; 3]| px.chunks_exact(3).filter(|p| *p == c).count();
        assert!(count(PALETTE[0]) > 50 && count(PALETTE[1]) > 20);
        // Anti-aliased glyphs leave grey levels that no line or fill has.
        let greys = px
            .chunks_exact(3)
            .filter(|p| p[0] == p[1] && p[1] == p[2] && (30..180).contains(&p[0]))
            .count();
        assert!(greys > 200, "{greys} text pixels");
        // The legend has a label per series: without the names, fewer pixels
        // of text.
        let bare = Plot {
            series: plot
                .series
                .iter()
                .map(|s| Series {
                    name: String::new(),
                    ..s.clone()
                })
                .collect(),
            ..plot.clone()
        }
        .render()
        .unwrap();
        assert_ne!(bare.rgb, px);
    }

    #[test]
    fn an_empty_plot_still_draws() {
        let img = Plot {
            title: String::new(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: vec![],
            legend_at: LegendAt::LowerLeft,
        }
        .render()
        .unwrap();
        assert_eq!((img.width, img.height), PLOT_SIZE_PX);
    }

    #[test]
    fn a_gallery_places_tiles_and_refuses_a_short_buffer() {
        let tile = |label: &str, c: u8| Tile {
            label: label.into(),
            width: 40,
            height: 30,
            rgb: vec![c; 40 * 30 * 3],
        };
        let g = Gallery {
            tiles: vec![tile("one", 200), tile("two", 100)],
        };
        let img = g.render().unwrap();
        assert_eq!(img.width, 40 * 2 + GAP_PX * 3);
        let at = |x: u32, y: u32| img.rgb[((y * img.width + x) * 3) as usize];
        assert_eq!(at(GAP_PX + 20, GAP_PX + 15), 200);
        assert_eq!(at(2 * GAP_PX + 60, GAP_PX + 15), 100);
        let mut bad = g.clone();
        bad.tiles[1].rgb.pop();
        let err = bad.render().unwrap_err().to_string();
        assert!(err.contains("tile 1 (two)"), "{err}");
        let huge = Gallery {
            tiles: vec![Tile {
                label: String::new(),
                width: MAX_SIDE_PX,
                height: 1,
                rgb: vec![0; MAX_SIDE_PX as usize * 3],
            }],
        };
        let err = huge.render().unwrap_err().to_string();
        assert!(err.contains("limit is 8192"), "{err}");
    }

    #[test]
    fn linear_ticks_drop_trailing_zeros() {
        let v: Vec<String> = [20.0, -12.5, 0.0, -0.0001, 0.125, 100.0]
            .iter()
            .map(|v| linear_label(*v))
            .collect();
        assert_eq!(v, ["20", "-12.5", "0", "0", "0.125", "100"]);
    }

    #[test]
    fn a_scatter_draws_each_panels_series_in_palette_colours() {
        let panel = |title: &str, k: usize| ScatterPanel {
            title: title.into(),
            series: (0..k)
                .map(|i| Series {
                    name: format!("s{i}"),
                    points: vec![(i as f64, 1.0), (i as f64, 2.0), (f64::NAN, 0.0)],
                })
                .collect(),
        };
        let sc = Scatter {
            x_label: "x".into(),
            y_label: "y".into(),
            x_range: (-1.0, 4.0),
            y_range: (0.0, 3.0),
            panels: vec![panel("one", 3), panel("two", 2)],
        };
        let img = sc.render().unwrap();
        assert_eq!(
            (img.width, img.height),
            (2 * SCATTER_PANEL_PX.0, SCATTER_PANEL_PX.1)
        );
        // Count a colour in the left and the right panel separately.
        let count = |c: [u8; 3], right: bool| {
            img.rgb
                .chunks_exact(3)
                .enumerate()
                .filter(|(i, p)| {
                    let x = (*i as u32) % img.width;
                    (x >= SCATTER_PANEL_PX.0) == right && *p == c
                })
                .count()
        };
        assert!(count(PALETTE[2], false) > 100, "third series, left");
        assert_eq!(count(PALETTE[2], true), 0, "no third series on the right");
        assert!(count(PALETTE[1], true) > 100, "second series, right");
        let wide = Scatter {
            panels: vec![panel("p", 1); 20],
            ..sc.clone()
        };
        let err = wide.render().unwrap_err().to_string();
        assert!(err.contains("scatter width"), "{err}");
    }
}

/// A line plot on linear axes from zero (time series such as a soak's
/// memory against time), with the same look as [`Plot`].
#[derive(Debug, Clone)]
pub struct LinearPlot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub legend_at: LegendAt,
}

impl LinearPlot {
    /// Draws the plot into a [`PLOT_SIZE_PX`] picture.
    pub fn render(&self) -> Result<RgbImage, PlotError> {
        render_with(|root| self.draw(root))
    }

    /// Draws the plot and writes it as PNG.
    pub fn write_png(&self, path: &Path) -> Result<(), PlotError> {
        self.render()?.write_png(path)
    }

    fn draw(&self, root: &DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), PlotError> {
        let finite = |s: &Series| -> Vec<(f64, f64)> {
            s.points
                .iter()
                .copied()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .collect()
        };
        let all: Vec<(f64, f64)> = self.series.iter().flat_map(finite).collect();
        let top = |v: f64| if v > 0.0 { v * 1.1 } else { 1.0 };
        let x1 = top(all.iter().map(|p| p.0).fold(0.0, f64::max));
        let y1 = top(all.iter().map(|p| p.1).fold(0.0, f64::max));
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, (FAMILY, 20))
            .margin(14)
            .x_label_area_size(48)
            .y_label_area_size(72)
            .build_cartesian_2d(0.0..x1, 0.0..y1)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, 16))
            .bold_line_style(RGBColor(200, 200, 200))
            .light_line_style(RGBColor(236, 236, 236))
            .draw()
            .map_err(draw_err)?;
        for (i, s) in self.series.iter().enumerate() {
            let [r, g, b] = PALETTE[i % PALETTE.len()];
            let colour = RGBColor(r, g, b);
            let line = colour.stroke_width(2);
            chart
                .draw_series(LineSeries::new(finite(s), line))
                .map_err(draw_err)?
                .label(&s.name)
                .legend(move |(x, y)| PathElement::new(vec![(x - 10, y), (x + 10, y)], line));
        }
        draw_legend(&mut chart, self.legend_at)
    }
}
