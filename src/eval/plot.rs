//! Small chart rendering to PNG for the evaluation report: line charts (training curves, optionally with a
//! log y axis), 2D scatter plots (PCA of latents, optionally joined in order as trajectories) and grouped bar
//! charts (per-action metrics).
//!
//! Hand-written on purpose: headless CI machines have no system fonts, and a plotting stack with font backends
//! is a large dependency for three chart kinds, where a few hundred lines do. Text uses the public-domain
//! `font8x8` bitmap glyphs (ASCII; any other character prints as `?`), titles are doubled pixel for pixel,
//! lines are 2 px Bresenham strokes, markers are filled discs, nothing is anti-aliased. Rendering is
//! deterministic, so the tests below check pixels.

use std::path::Path;

type Rgb = [u8; 3];

/// Series colours (matplotlib's tab10, then two more), used in series order and cycled past the end.
#[rustfmt::skip]
pub const PALETTE: [[u8; 3]; 12] = [
    [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75],
    [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207], [57, 59, 121], [99, 121, 57],
];

const WHITE: Rgb = [255, 255, 255];
const INK: Rgb = [34, 34, 34];
const GRID: Rgb = [228, 228, 228];
const BOX: Rgb = [170, 170, 170];
/// Longest legend label, in characters; longer ones are truncated.
const LEGEND_CHARS: usize = 40;

fn colour(i: usize) -> Rgb {
    PALETTE[i % PALETTE.len()]
}

/// One named sequence of `(x, y)` points. Points with a NaN or infinite coordinate are skipped, both when
/// drawing and when choosing the axis ranges.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Series {
    /// Legend text; an empty label leaves the series out of the legend.
    pub label: String,
    /// Data points, in drawing order.
    pub points: Vec<(f64, f64)>,
}

/// Lines through each series' points in order (training curves). Consecutive usable points are joined; a
/// skipped point leaves a gap, and a point with no usable neighbour is drawn as a marker.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LineChart {
    /// Text above the plot, doubled in size when it fits.
    pub title: String,
    /// Text under the x axis.
    pub x_label: String,
    /// Text left of the y axis, reading upwards.
    pub y_label: String,
    /// The curves, coloured from [`PALETTE`] in order.
    pub series: Vec<Series>,
    /// Logarithmic y axis with decade ticks; non-positive y values are skipped.
    pub log_y: bool,
}

/// Points as markers, one colour per group (a 2D PCA projection, say).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ScatterChart {
    /// Text above the plot.
    pub title: String,
    /// Text under the x axis.
    pub x_label: String,
    /// Text left of the y axis.
    pub y_label: String,
    /// Point groups, coloured from [`PALETTE`] in order and named in the legend.
    pub groups: Vec<Series>,
    /// Also join each group's points in order with a line (trajectories), markers on top.
    pub connect: bool,
}

/// Grouped bars: one slot per category along x, one bar per series within each slot, y from 0 (or below, for
/// negative values) to `y_max` or the data maximum, with value grid lines.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BarChart {
    /// Text above the plot.
    pub title: String,
    /// Text left of the y axis.
    pub y_label: String,
    /// Category names, written under their slots (truncated, or on two alternating rows, when crowded).
    pub categories: Vec<String>,
    /// `(label, values)`: `values[i]` is the bar in category `i`; a missing or non-finite value draws no bar.
    pub series: Vec<(String, Vec<f64>)>,
    /// Fixed top of the y axis (`Some(1.0)` for rates, say); `None` fits the data maximum with 5% headroom.
    pub y_max: Option<f64>,
}

/// An 8-bit RGB image, rows top to bottom, 3 bytes a pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height * 3` bytes, row-major.
    pub rgb: Vec<u8>,
}

/// Pixel rectangle, both ends inclusive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Rect {
    x0: i64,
    y0: i64,
    x1: i64,
    y1: i64,
}

fn rect(x0: i64, y0: i64, x1: i64, y1: i64) -> Rect {
    Rect { x0, y0, x1, y1 }
}

impl Rect {
    fn contains(&self, x: i64, y: i64) -> bool {
        x >= self.x0 && x <= self.x1 && y >= self.y0 && y <= self.y1
    }
}

/// Rounds a pixel coordinate, keeping absurd values in a range that cannot overflow or loop for long.
fn px(v: f64) -> i64 {
    v.round().clamp(-1.0e5, 1.0e5) as i64
}

fn glyph(c: char) -> [u8; 8] {
    let i = if c.is_ascii() {
        c as usize
    } else {
        '?' as usize
    };
    font8x8::legacy::BASIC_LEGACY[i]
}

fn text_width(s: &str, scale: i64) -> i64 {
    s.chars().count() as i64 * 8 * scale
}

/// `s` cut to at most `max` characters, a cut one ending in '.'.
fn fit(s: &str, max: usize) -> String {
    if s.chars().count() <= max {
        return s.to_string();
    }
    let mut t: String = s.chars().take(max.saturating_sub(1)).collect();
    if max > 0 {
        t.push('.');
    }
    t
}

impl Image {
    fn new(width: u32, height: u32) -> Image {
        let rgb = vec![255; width as usize * height as usize * 3];
        Image { width, height, rgb }
    }

    /// The colour at `(x, y)`; white outside the image or past the end of a short `rgb` buffer.
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        if x >= self.width || y >= self.height {
            return WHITE;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        self.rgb.get(i..i + 3).map_or(WHITE, |p| [p[0], p[1], p[2]])
    }

    /// The image as an 8-bit RGB PNG file. A short `rgb` buffer is padded with white and a long one cut; an
    /// image with a zero dimension (which PNG cannot hold) gives an empty vector.
    pub fn encode_png(&self) -> Vec<u8> {
        let mut data = self.rgb.clone();
        data.resize(self.width as usize * self.height as usize * 3, 255);
        let mut out = Vec::new();
        let result = (|| -> Result<(), png::EncodingError> {
            let mut encoder = png::Encoder::new(&mut out, self.width, self.height);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            let mut writer = encoder.write_header()?;
            writer.write_image_data(&data)?;
            writer.finish()
        })();
        if result.is_err() {
            out.clear();
        }
        out
    }

    fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        if let Some(p) = self.rgb.get_mut(i..i + 3) {
            p.copy_from_slice(&c);
        }
    }

    fn fill(&mut self, r: Rect, c: Rgb) {
        for y in r.y0.max(0)..=r.y1.min(self.height as i64 - 1) {
            for x in r.x0.max(0)..=r.x1.min(self.width as i64 - 1) {
                self.put(x, y, c);
            }
        }
    }

    fn outline(&mut self, r: Rect, c: Rgb) {
        self.fill(Rect { y1: r.y0, ..r }, c);
        self.fill(Rect { y0: r.y1, ..r }, c);
        self.fill(Rect { x1: r.x0, ..r }, c);
        self.fill(Rect { x0: r.x1, ..r }, c);
    }

    /// A 2 px wide line from `a` to `b` (a DDA stepping one pixel along the major axis, so both ends are
    /// exact), only where it falls inside `clip`.
    fn line(&mut self, a: (i64, i64), b: (i64, i64), c: Rgb, clip: &Rect) {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let n = dx.abs().max(dy.abs()).max(1);
        for k in 0..=n {
            let (x, y) = (
                a.0 + (dx as f64 * k as f64 / n as f64).round() as i64,
                a.1 + (dy as f64 * k as f64 / n as f64).round() as i64,
            );
            for (x, y) in [(x, y), (x + 1, y), (x, y + 1), (x + 1, y + 1)]
                .into_iter()
                .filter(|&(x, y)| clip.contains(x, y))
            {
                self.put(x, y, c);
            }
        }
    }

    /// A filled disc of radius `r` centred on `(cx, cy)`, clipped to `clip`.
    fn disc(&mut self, cx: i64, cy: i64, r: i64, c: Rgb, clip: &Rect) {
        for y in cy - r..=cy + r {
            for x in cx - r..=cx + r {
                if (x - cx).pow(2) + (y - cy).pow(2) <= r * r + r && clip.contains(x, y) {
                    self.put(x, y, c);
                }
            }
        }
    }

    /// `s` in 8x8 glyphs, each font pixel a `scale` x `scale` block: left to right with its top-left corner at
    /// `(x, y)`, or when `up`, turned a quarter anticlockwise (reading upwards) with its bottom-left corner there.
    fn text(&mut self, x: i64, y: i64, s: &str, scale: i64, up: bool, c: Rgb) {
        for (k, ch) in s.chars().enumerate() {
            for (row, bits) in glyph(ch).iter().enumerate() {
                for col in (0..8).filter(|col| bits >> col & 1 == 1) {
                    let (along, across) = ((k as i64 * 8 + col) * scale, row as i64 * scale);
                    let (gx, gy) = if up {
                        (x + across, y - along - scale + 1)
                    } else {
                        (x + along, y + across)
                    };
                    self.fill(rect(gx, gy, gx + scale - 1, gy + scale - 1), c);
                }
            }
        }
    }
}

/// Linear (or log10) map from data values `lo..hi` onto pixel coordinates `p_lo..p_hi`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Axis {
    lo: f64,
    hi: f64,
    p_lo: f64,
    p_hi: f64,
    log: bool,
}

impl Axis {
    fn new(lo: f64, hi: f64, p_lo: f64, p_hi: f64, log: bool) -> Axis {
        Axis {
            lo,
            hi,
            p_lo,
            p_hi,
            log,
        }
    }

    fn map(&self, v: f64) -> f64 {
        let (a, b, t) = if self.log {
            (self.lo.log10(), self.hi.log10(), v.log10())
        } else {
            (self.lo, self.hi, v)
        };
        if b == a {
            return (self.p_lo + self.p_hi) / 2.0;
        }
        self.p_lo + (t - a) / (b - a) * (self.p_hi - self.p_lo)
    }
}

/// 10^k as the double nearest to it (what the literal `1ek` gives), for exact tick values.
fn pow10(k: i32) -> f64 {
    format!("1e{k}").parse().unwrap_or(10f64.powi(k))
}

/// Smallest and largest of the finite values, or `None` if there are none.
fn extent(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// A linear axis range around the data: 5% margin each side, ±10% (±1 around 0) for a single value,
/// `0..1` without data.
fn pad_range(r: Option<(f64, f64)>) -> (f64, f64) {
    match r {
        None => (0.0, 1.0),
        Some((lo, hi)) if hi == lo => {
            let d = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
            (lo - d, hi + d)
        }
        Some((lo, hi)) => {
            let m = 0.05 * (hi - lo);
            let m = if m.is_finite() { m } else { 0.0 };
            (lo - m, hi + m)
        }
    }
}

/// A log axis range: the data's positive extent widened to whole decades (at least one).
fn log_range(r: Option<(f64, f64)>) -> (f64, f64) {
    let Some((lo, hi)) = r else {
        return (1.0, 10.0);
    };
    let klo = (lo.log10().floor() as i32).clamp(-300, 300);
    let khi = (hi.log10().ceil() as i32).clamp(-300, 300).max(klo + 1);
    (pow10(klo), pow10(khi))
}

/// Ticks at the multiples of a 1, 2 or 5 x 10^n step inside `lo..=hi`, the step chosen for 4 to 8 ticks,
/// closest to 6 (the larger step on a tie; the count closest to 6 when no step gives 4 to 8). Tick values are exact decimals (`0.6`, not `0.6000000000000001`).
fn nice_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = hi - lo;
    if !(span > 0.0 && span.is_finite()) {
        return if lo.is_finite() { vec![lo] } else { Vec::new() };
    }
    let e0 = span.log10().floor() as i32;
    let mut best: Option<(i64, i32, i64, i64)> = None; // (mantissa, exponent, first multiple, last multiple)
    for e in e0 - 2..=e0 + 1 {
        for m in [1i64, 2, 5] {
            let step = m as f64 * pow10(e);
            let (first, last) = (
                (lo / step - 1e-9).ceil() as i64,
                (hi / step + 1e-9).floor() as i64,
            );
            let n = last - first + 1;
            // 4 to 8 ticks when some step gives them; otherwise (a span just over a 1-2-5 boundary)
            // the count closest to 6, never fewer than 2.
            let score = |n: i64| ((!(4..=8).contains(&n)) as i64, (n - 6).abs());
            if n >= 2 && best.is_none_or(|(_, _, f, l)| score(n) <= score(l - f + 1)) {
                best = Some((m, e, first, last));
            }
        }
    }
    let Some((m, e, first, last)) = best else {
        return vec![lo, hi];
    };
    let value = |i: i64| {
        if e >= 0 {
            (i * m) as f64 * pow10(e)
        } else {
            (i * m) as f64 / pow10(-e)
        }
    };
    (first..=last).map(value).collect()
}

/// Decade ticks `10^k` from `lo` to `hi` (both powers of ten), every second or further decade past 8 ticks.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let (klo, khi) = (lo.log10().round() as i32, hi.log10().round() as i32);
    let every = ((khi - klo) / 8 + 1).max(1) as usize;
    (klo..=khi).step_by(every).map(pow10).collect()
}

/// Compact tick label: at most 6 significant digits, plain decimals from 0.01 to 1e5 (`0.25`, `1500`),
/// exponent form outside (`1e-3`, `2.5e6`), no float tails.
fn format_tick(v: f64) -> String {
    if v == 0.0 {
        return "0".to_string();
    }
    let r: f64 = format!("{v:.5e}").parse().unwrap_or(v);
    if (1e-2..1e5).contains(&r.abs()) {
        format!("{r}")
    } else {
        format!("{r:e}")
    }
}

fn labelled(ticks: Vec<f64>) -> Vec<(f64, String)> {
    ticks.into_iter().map(|t| (t, format_tick(t))).collect()
}

/// Size of the title: doubled when it fits the width.
fn title_scale(title: &str, width: i64) -> i64 {
    1 + i64::from(text_width(title, 2) + 16 <= width)
}

/// The plot area left by the title, tick labels (`y_chars` wide, `x_rows` rows), axis labels and `right`.
fn layout(
    width: u32,
    height: u32,
    texts: [&str; 3],
    y_chars: usize,
    x_rows: i64,
    right: i64,
) -> Rect {
    let (w, h, [title, x_label, y_label]) = (width as i64, height as i64, texts);
    let top = if title.is_empty() {
        12
    } else {
        18 + 8 * title_scale(title, w)
    };
    let left = 14 + if y_label.is_empty() { 0 } else { 14 } + 8 * y_chars as i64;
    let bottom = 12 + 10 * x_rows + if x_label.is_empty() { 0 } else { 14 };
    rect(
        left,
        top,
        (w - 1 - right).max(left + 1),
        (h - 1 - bottom).max(top + 1),
    )
}

/// Where a chart's data lands: the plot area, the two axes, tick marks as (pixel, label), legend side.
struct Frame {
    plot: Rect,
    x: Axis,
    y: Axis,
    xt: Vec<(i64, String)>,
    yt: Vec<(i64, String)>,
    outside: bool,
}

/// A chart's legend: entries with a label, the box size, and whether it must go right of the plot (many
/// entries, or too wide to sit inside).
struct Legend {
    entries: Vec<(String, Rgb)>,
    w: i64,
    h: i64,
    outside: bool,
}

fn legend_for(labels: impl Iterator<Item = String>, width: u32) -> Legend {
    let entries: Vec<(String, Rgb)> = labels
        .enumerate()
        .filter(|(_, l)| !l.is_empty())
        .map(|(i, l)| (fit(&l, LEGEND_CHARS), colour(i)))
        .collect();
    let chars = entries
        .iter()
        .map(|(l, _)| l.chars().count())
        .max()
        .unwrap_or(0) as i64;
    let (w, h) = (30 + 8 * chars, 8 + 12 * entries.len() as i64);
    let outside = entries.len() > 8 || w * 2 > width as i64 - 100;
    Legend {
        entries,
        w,
        h,
        outside,
    }
}

impl Legend {
    /// Whether a legend that would hide data inside the plot may move right of it instead (leaving the plot
    /// at least 60% of the width).
    fn can_move(&self, width: u32) -> bool {
        !self.outside && self.w + 18 <= width as i64 * 2 / 5
    }
}

/// Light grid lines at the ticks, strictly inside the plot area.
fn grid(img: &mut Image, f: &Frame) {
    let p = f.plot;
    for &(y, _) in f.yt.iter().filter(|(y, _)| *y > p.y0 && *y < p.y1) {
        img.fill(Rect { y0: y, y1: y, ..p }, GRID);
    }
    for &(x, _) in f.xt.iter().filter(|(x, _)| *x > p.x0 && *x < p.x1) {
        img.fill(Rect { x0: x, x1: x, ..p }, GRID);
    }
}

/// Frame, tick marks and labels, title and axis labels.
fn decorate(img: &mut Image, f: &Frame, [title, x_label, y_label]: [&str; 3]) {
    let (w, h, p) = (img.width as i64, img.height as i64, f.plot);
    let b = rect(p.x0 - 1, p.y0 - 1, p.x1 + 1, p.y1 + 1);
    img.outline(b, INK);
    for (x, s) in &f.xt {
        img.fill(rect(*x, b.y1 + 1, *x, b.y1 + 4), INK);
        img.text(x - text_width(s, 1) / 2, b.y1 + 7, s, 1, false, INK);
    }
    for (y, s) in &f.yt {
        img.fill(rect(b.x0 - 4, *y, b.x0 - 1, *y), INK);
        img.text(b.x0 - 6 - text_width(s, 1), y - 4, s, 1, false, INK);
    }
    if !title.is_empty() {
        let scale = title_scale(title, w);
        let t = fit(title, ((w - 8) / (8 * scale)).max(0) as usize);
        img.text((w - text_width(&t, scale)) / 2, 8, &t, scale, false, INK);
    }
    if !x_label.is_empty() {
        let t = fit(x_label, ((p.x1 - p.x0) / 8).max(0) as usize);
        img.text(
            (p.x0 + p.x1 - text_width(&t, 1)) / 2,
            h - 13,
            &t,
            1,
            false,
            INK,
        );
    }
    if !y_label.is_empty() {
        let t = fit(y_label, ((p.y1 - p.y0) / 8).max(0) as usize);
        img.text(6, (p.y0 + p.y1 + text_width(&t, 1)) / 2, &t, 1, true, INK);
    }
}

/// The legend box: right of the plot when `f.outside`, else in the inner corner (upper right first) that
/// covers the fewest of the `samples` (pixels the data occupies). Returns whether it hides any of them.
fn draw_legend(img: &mut Image, f: &Frame, legend: &Legend, samples: &[(i64, i64)]) -> bool {
    let (p, lw, lh) = (f.plot, legend.w, legend.h);
    if legend.entries.is_empty() {
        return false;
    }
    let covered = |&(cx, cy): &(i64, i64)| {
        samples
            .iter()
            .filter(|&&(sx, sy)| {
                sx >= cx - 3 && sx <= cx + lw + 3 && sy >= cy - 3 && sy <= cy + lh + 3
            })
            .count()
    };
    let corners = [
        (p.x1 - 6 - lw, p.y0 + 6),
        (p.x0 + 6, p.y0 + 6),
        (p.x1 - 6 - lw, p.y1 - 6 - lh),
        (p.x0 + 6, p.y1 - 6 - lh),
    ];
    let (x, y) = if f.outside {
        (p.x1 + 12, p.y0)
    } else {
        corners
            .into_iter()
            .min_by_key(covered)
            .unwrap_or(corners[0])
    };
    let r = rect(x, y, x + lw - 1, y + lh - 1);
    img.fill(r, WHITE);
    img.outline(r, BOX);
    for (i, (label, c)) in legend.entries.iter().enumerate() {
        let ey = y + 4 + 12 * i as i64;
        img.fill(rect(x + 6, ey, x + 19, ey + 7), *c);
        img.text(x + 24, ey, label, 1, false, INK);
    }
    !f.outside && covered(&(x, y)) > 0
}

/// Lines between consecutive present points (when `lines`), a marker of radius `marker_r` on every point
/// (when > 0; else radius 3 on points with no present neighbour), recording occupied pixels in `samples`.
fn polyline(
    img: &mut Image,
    pts: &[Option<(i64, i64)>],
    c: Rgb,
    clip: &Rect,
    lines: bool,
    marker_r: i64,
    samples: &mut Vec<(i64, i64)>,
) {
    for (i, p) in pts.iter().enumerate() {
        let Some(a) = *p else { continue };
        let next = pts.get(i + 1).copied().flatten().filter(|_| lines);
        let prev = i.checked_sub(1).and_then(|j| pts[j]).filter(|_| lines);
        if let Some(b) = next {
            img.line(a, b, c, clip);
            let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()) / 4).max(1);
            samples.extend((0..n).map(|k| (a.0 + (b.0 - a.0) * k / n, a.1 + (b.1 - a.1) * k / n)));
        }
        samples.push(a);
        if marker_r > 0 || (next.is_none() && prev.is_none()) {
            img.disc(a.0, a.1, marker_r.max(3), c, clip);
        }
    }
}

/// What line and scatter charts have in common: two numeric axes fitted to the series' usable points.
struct Xy<'a> {
    texts: [&'a str; 3],
    series: &'a [Series],
    log_y: bool,
    /// Join consecutive points; markers only on isolated points unless `marker_r` > 0.
    lines: bool,
    marker_r: i64,
}

impl Xy<'_> {
    fn usable(&self, (x, y): (f64, f64)) -> bool {
        x.is_finite() && y.is_finite() && (!self.log_y || y > 0.0)
    }

    fn legend(&self, width: u32) -> Legend {
        legend_for(self.series.iter().map(|s| s.label.clone()), width)
    }

    fn frame(&self, width: u32, height: u32, outside: bool) -> Frame {
        let points: Vec<(f64, f64)> = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().copied())
            .filter(|&p| self.usable(p))
            .collect();
        let (legend, log_y) = (self.legend(width), self.log_y);
        let outside = outside || legend.outside;
        let (xlo, xhi) = pad_range(extent(points.iter().map(|p| p.0)));
        let ys = extent(points.iter().map(|p| p.1));
        let (ylo, yhi) = if log_y { log_range(ys) } else { pad_range(ys) };
        let xs = labelled(nice_ticks(xlo, xhi));
        let ys = labelled(if log_y {
            log_ticks(ylo, yhi)
        } else {
            nice_ticks(ylo, yhi)
        });
        let y_chars = ys.iter().map(|(_, s)| s.len()).max().unwrap_or(1);
        let last_x = xs.last().map_or(0, |(_, s)| s.len() as i64);
        let right = if outside {
            legend.w + 18
        } else {
            (4 * last_x + 4).max(12)
        };
        let plot = layout(width, height, self.texts, y_chars, 1, right);
        let x = Axis::new(xlo, xhi, plot.x0 as f64, plot.x1 as f64, false);
        let y = Axis::new(ylo, yhi, plot.y1 as f64, plot.y0 as f64, log_y);
        let xt = xs.into_iter().map(|(t, s)| (px(x.map(t)), s)).collect();
        let yt = ys.into_iter().map(|(t, s)| (px(y.map(t)), s)).collect();
        Frame {
            plot,
            x,
            y,
            xt,
            yt,
            outside,
        }
    }

    /// The chart with the legend inside the plot, or moved right of it where it would hide data.
    fn render(&self, width: u32, height: u32) -> Image {
        let (img, hides) = self.draw(width, height, false);
        if hides && self.legend(width).can_move(width) {
            self.draw(width, height, true).0
        } else {
            img
        }
    }

    fn draw(&self, width: u32, height: u32, outside: bool) -> (Image, bool) {
        let f = self.frame(width, height, outside);
        let mut img = Image::new(width, height);
        grid(&mut img, &f);
        let mut samples = Vec::new();
        for (i, s) in self.series.iter().enumerate() {
            let pts: Vec<_> = s
                .points
                .iter()
                .map(|&p| self.usable(p).then(|| (px(f.x.map(p.0)), px(f.y.map(p.1)))))
                .collect();
            polyline(
                &mut img,
                &pts,
                colour(i),
                &f.plot,
                self.lines,
                self.marker_r,
                &mut samples,
            );
        }
        decorate(&mut img, &f, self.texts);
        let hides = draw_legend(&mut img, &f, &self.legend(width), &samples);
        (img, hides)
    }
}

impl LineChart {
    fn xy(&self) -> Xy<'_> {
        Xy {
            texts: [&self.title, &self.x_label, &self.y_label],
            series: &self.series,
            log_y: self.log_y,
            lines: true,
            marker_r: 0,
        }
    }

    /// Draws the chart on a `width` x `height` white image; the legend sits in the emptiest inner corner, or
    /// right of the plot when there are many series or it would hide data.
    pub fn render(&self, width: u32, height: u32) -> Image {
        self.xy().render(width, height)
    }
}

impl ScatterChart {
    fn xy(&self) -> Xy<'_> {
        let r = if self.groups.iter().map(|g| g.points.len()).sum::<usize>() > 500 {
            2
        } else {
            3
        };
        Xy {
            texts: [&self.title, &self.x_label, &self.y_label],
            series: &self.groups,
            log_y: false,
            lines: self.connect,
            marker_r: r,
        }
    }

    /// Draws the chart on a `width` x `height` white image, markers of radius 3 (2 past 500 points); the legend
    /// sits in the emptiest inner corner, or right of the plot when there are many groups or it would hide data.
    pub fn render(&self, width: u32, height: u32) -> Image {
        self.xy().render(width, height)
    }
}

impl BarChart {
    fn n_categories(&self) -> usize {
        self.series
            .iter()
            .map(|(_, v)| v.len())
            .fold(self.categories.len(), usize::max)
            .max(1)
    }

    fn legend(&self, width: u32) -> Legend {
        legend_for(self.series.iter().map(|s| s.0.clone()), width)
    }

    /// Frame with x = category slots `0..n` over the plot's full width and y mapped onto pixel edges, so a bar
    /// from 0 to the top covers the plot's rows exactly; and the number of category label rows (1 or 2).
    fn frame(&self, width: u32, height: u32, outside: bool) -> (Frame, i64) {
        let (min, max) =
            extent(self.series.iter().flat_map(|(_, v)| v.iter().copied())).unwrap_or((0.0, 0.0));
        let lo = if min < 0.0 { min * 1.05 } else { 0.0 };
        let hi = self
            .y_max
            .filter(|m| m.is_finite())
            .unwrap_or(if max > 0.0 { max * 1.05 } else { 0.0 });
        let hi = if hi > lo { hi } else { lo + 1.0 };
        let ys = labelled(nice_ticks(lo, hi));
        let y_chars = ys.iter().map(|(_, s)| s.len()).max().unwrap_or(1);
        let legend = self.legend(width);
        let outside = outside || legend.outside;
        let (texts, right) = (
            [self.title.as_str(), "", &self.y_label],
            if outside { legend.w + 18 } else { 12 },
        );
        let plot = layout(width, height, texts, y_chars, 1, right);
        let slot = (plot.x1 - plot.x0 + 1) as f64 / self.n_categories() as f64;
        let longest = self
            .categories
            .iter()
            .map(|c| c.chars().count())
            .max()
            .unwrap_or(0) as f64;
        let rows = if self.n_categories() > 1 && longest * 8.0 > slot - 4.0 {
            2
        } else {
            1
        };
        let plot = layout(width, height, texts, y_chars, rows, right);
        let x = Axis::new(
            0.0,
            self.n_categories() as f64,
            plot.x0 as f64,
            (plot.x1 + 1) as f64,
            false,
        );
        let y = Axis::new(lo, hi, (plot.y1 + 1) as f64, plot.y0 as f64, false);
        let yt = ys.into_iter().map(|(t, s)| (px(y.map(t)), s)).collect();
        (
            Frame {
                plot,
                x,
                y,
                xt: Vec::new(),
                yt,
                outside,
            },
            rows,
        )
    }

    /// Pixel columns `[left, right)` of series `si`'s bar in category `ci`: the series share the middle 80% of
    /// the slot.
    fn bar_columns(&self, x: &Axis, ci: usize, si: usize) -> (i64, i64) {
        let (l, r) = (x.map(ci as f64), x.map(ci as f64 + 1.0));
        let bw = 0.8 * (r - l) / self.series.len().max(1) as f64;
        let left = l + 0.1 * (r - l) + bw * si as f64;
        let (a, b) = (px(left), px(left + bw));
        (a, b.max(a + 1))
    }

    /// Draws the chart on a `width` x `height` white image; the legend sits in the emptiest inner corner, or
    /// right of the plot when there are many series or it would hide bars.
    pub fn render(&self, width: u32, height: u32) -> Image {
        let (img, hides) = self.draw(width, height, false);
        if hides && self.legend(width).can_move(width) {
            self.draw(width, height, true).0
        } else {
            img
        }
    }

    fn draw(&self, width: u32, height: u32, outside: bool) -> (Image, bool) {
        let (f, rows) = self.frame(width, height, outside);
        let (mut img, p) = (Image::new(width, height), f.plot);
        grid(&mut img, &f);
        let zero = px(f.y.map(0.0));
        let mut samples = Vec::new();
        for (si, (_, values)) in self.series.iter().enumerate() {
            for (ci, &v) in values.iter().enumerate().filter(|(_, v)| v.is_finite()) {
                let (l, r) = self.bar_columns(&f.x, ci, si);
                let t = px(f.y.map(v.clamp(f.y.lo, f.y.hi)));
                let (top, bottom) = if t <= zero { (t, zero) } else { (zero, t) };
                if bottom > top {
                    img.fill(
                        rect(
                            l.max(p.x0),
                            top.max(p.y0),
                            (r - 1).min(p.x1),
                            (bottom - 1).min(p.y1),
                        ),
                        colour(si),
                    );
                    samples.extend(
                        (l..r)
                            .step_by(3)
                            .flat_map(|x| (top..bottom).step_by(3).map(move |y| (x, y))),
                    );
                }
            }
        }
        if f.y.lo < 0.0 {
            img.fill(
                Rect {
                    y0: zero,
                    y1: zero,
                    ..p
                },
                INK,
            );
        }
        decorate(&mut img, &f, [&self.title, "", &self.y_label]);
        let slot = (f.x.map(1.0) - f.x.map(0.0)).max(0.0);
        let cap = ((if rows == 2 {
            2.0 * slot - 8.0
        } else {
            slot - 4.0
        }) / 8.0)
            .max(0.0) as usize;
        for (ci, name) in self.categories.iter().enumerate() {
            let (t, cx) = (fit(name, cap), px(f.x.map(ci as f64 + 0.5)));
            let x =
                (cx - text_width(&t, 1) / 2).clamp(0, (width as i64 - text_width(&t, 1)).max(0));
            img.text(x, p.y1 + 9 + 10 * (ci as i64 % rows), &t, 1, false, INK);
        }
        let hides = draw_legend(&mut img, &f, &self.legend(width), &samples);
        (img, hides)
    }
}

/// Writes `image` as a PNG file at `path` through [`crate::util::write::write_atomic`] (a
/// temporary file beside it, renamed over `path`), so no reader ever sees a half-written file.
/// An image with a zero dimension is an `InvalidInput` error.
pub fn write_png(path: &Path, image: &Image) -> std::io::Result<()> {
    let bytes = image.encode_png();
    if bytes.is_empty() {
        let msg = format!(
            "cannot encode a {}x{} image as PNG",
            image.width, image.height
        );
        return Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, msg));
    }
    crate::util::write::write_atomic(path, |f| f.write_all(&bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(label: &str, points: Vec<(f64, f64)>) -> Series {
        Series {
            label: label.to_string(),
            points,
        }
    }

    fn diagonal(points: Vec<(f64, f64)>) -> LineChart {
        let (title, x_label, y_label) =
            ("Loss".to_string(), "step".to_string(), "value".to_string());
        LineChart {
            title,
            x_label,
            y_label,
            series: vec![series("y = x", points)],
            log_y: false,
        }
    }

    fn unit_diagonal() -> Vec<(f64, f64)> {
        (0..=10)
            .map(|i| (i as f64 / 10.0, i as f64 / 10.0))
            .collect()
    }

    fn bars(categories: &[&str], series: Vec<(&str, Vec<f64>)>, y_max: Option<f64>) -> BarChart {
        let categories = categories.iter().map(|c| c.to_string()).collect();
        let series = series
            .into_iter()
            .map(|(l, v)| (l.to_string(), v))
            .collect();
        BarChart {
            title: "Per action".into(),
            y_label: "rate".into(),
            categories,
            series,
            y_max,
        }
    }

    fn at(img: &Image, x: i64, y: i64) -> Rgb {
        img.pixel(x as u32, y as u32)
    }

    #[test]
    fn line_through_plot_centre_and_white_elsewhere() {
        let chart = diagonal(unit_diagonal());
        let (img, f) = (chart.render(400, 300), chart.xy().frame(400, 300, false));
        let (cx, cy) = (px(f.x.map(0.5)), px(f.y.map(0.5)));
        assert!(
            (cx - (f.plot.x0 + f.plot.x1) / 2).abs() <= 1
                && (cy - (f.plot.y0 + f.plot.y1) / 2).abs() <= 1
        );
        assert_eq!(at(&img, cx, cy), PALETTE[0]);
        assert_eq!(at(&img, px(f.x.map(0.9)), px(f.y.map(0.1))), WHITE);
        // The frame is drawn just outside the plot area; the background outside it is white.
        assert_eq!((at(&img, f.plot.x0 - 1, cy), img.pixel(0, 0)), (INK, WHITE));
    }

    #[test]
    fn axis_mapping_is_exact() {
        let a = Axis::new(2.0, 6.0, 10.0, 110.0, false);
        assert_eq!(
            (a.map(2.0), a.map(6.0), a.map(4.0), a.map(3.0)),
            (10.0, 110.0, 60.0, 35.0)
        );
        let l = Axis::new(1e-3, 10.0, 200.0, 0.0, true);
        assert_eq!((l.map(1e-3), l.map(10.0), l.map(0.1)), (200.0, 0.0, 100.0));
        let f = diagonal(unit_diagonal()).xy().frame(400, 300, false);
        assert_eq!((f.x.lo, f.x.hi), (-0.05, 1.05));
        assert_eq!(
            (f.x.map(f.x.lo), f.x.map(f.x.hi)),
            (f.plot.x0 as f64, f.plot.x1 as f64)
        );
        assert_eq!(
            (f.y.map(f.y.lo), f.y.map(f.y.hi)),
            (f.plot.y1 as f64, f.plot.y0 as f64)
        );
    }

    #[test]
    fn nice_ticks_are_round_and_inside() {
        assert_eq!(nice_ticks(0.0, 1.0), vec![0.0, 0.2, 0.4, 0.6, 0.8, 1.0]);
        assert_eq!(nice_ticks(-0.05, 1.05), vec![0.0, 0.2, 0.4, 0.6, 0.8, 1.0]);
        assert_eq!(
            nice_ticks(0.0013, 0.0087),
            vec![0.002, 0.003, 0.004, 0.005, 0.006, 0.007, 0.008]
        );
        assert_eq!(nice_ticks(0.0, 7500.0), vec![0.0, 2000.0, 4000.0, 6000.0]);
        for (lo, hi) in [
            (-3.7, 12.2),
            (1e-9, 3e-9),
            (990.0, 1010.0),
            (0.0, 1e12),
            (5.0, 5.5),
        ] {
            let t = nice_ticks(lo, hi);
            assert!(
                (4..=8).contains(&t.len()) && t.iter().all(|&v| v >= lo && v <= hi),
                "{lo}..{hi}: {t:?}"
            );
        }
        // A span just past a 1-2-5 boundary (step 0.2 gives 9 ticks, 0.5 gives 3): the nearer count.
        assert_eq!(nice_ticks(-0.4226, 1.2319), vec![0.0, 0.5, 1.0]);
        assert_eq!(log_ticks(1e-3, 10.0), vec![1e-3, 1e-2, 0.1, 1.0, 10.0]);
        assert_eq!(
            log_ticks(1e-10, 1e10),
            (-10..=10).step_by(3).map(pow10).collect::<Vec<_>>()
        );
        assert_eq!(
            (log_range(Some((0.03, 0.7))), log_range(Some((1.0, 1.0)))),
            ((0.01, 1.0), (1.0, 10.0))
        );
    }

    #[test]
    fn tick_labels_are_compact() {
        let cases = [
            (0.2, "0.2"),
            (0.25, "0.25"),
            (1e-3, "1e-3"),
            (0.0015, "1.5e-3"),
            (1500.0, "1500"),
            (0.0, "0"),
            (-0.6, "-0.6"),
            (2e6, "2e6"),
            (0.01, "0.01"),
            (3.0 * 0.1, "0.3"),
        ];
        for (v, s) in cases {
            assert_eq!(format_tick(v), s);
        }
        assert_eq!(
            nice_ticks(0.0, 1.0)
                .into_iter()
                .map(format_tick)
                .collect::<Vec<_>>(),
            ["0", "0.2", "0.4", "0.6", "0.8", "1"]
        );
    }

    #[test]
    fn glyph_sets_exactly_its_bitmap() {
        let (mut img, bitmap) = (
            Image::new(20, 20),
            font8x8::legacy::BASIC_LEGACY['A' as usize],
        );
        img.text(3, 5, "A", 1, false, INK);
        for (x, y) in (0..20u32).flat_map(|x| (0..20u32).map(move |y| (x, y))) {
            let on = (3..11).contains(&x)
                && (5..13).contains(&y)
                && bitmap[(y - 5) as usize] >> (x - 3) & 1 == 1;
            assert_eq!(img.pixel(x, y), if on { INK } else { WHITE }, "({x}, {y})");
        }
        let (mut a, mut b, mut big) = (Image::new(30, 10), Image::new(30, 10), Image::new(20, 20));
        a.text(0, 0, "é", 1, false, INK);
        b.text(0, 0, "?", 1, false, INK);
        assert_eq!(a, b);
        big.text(0, 0, "A", 2, false, INK);
        for (x, y) in [(4, 0), (5, 1), (6, 3), (0, 6), (15, 15)] {
            assert_eq!(
                big.pixel(x as u32, y as u32),
                if bitmap[y / 2] >> (x / 2) & 1 == 1 {
                    INK
                } else {
                    WHITE
                }
            );
        }
    }

    #[test]
    fn bar_heights_follow_values() {
        let chart = bars(
            &["walk", "run", "jump"],
            vec![("model", vec![1.0, 0.0, 0.5])],
            Some(1.0),
        );
        let (img, (f, rows)) = (chart.render(300, 200), chart.frame(300, 200, false));
        let (p, c, col) = (f.plot, PALETTE[0], |ci| chart.bar_columns(&f.x, ci, 0));
        let mid = |ci| (col(ci).0 + col(ci).1) / 2;
        assert_eq!(rows, 1);
        // Value y_max fills the plot from its top row (the frame just above) to its bottom row.
        assert_eq!(
            (
                at(&img, mid(0), p.y0),
                at(&img, mid(0), p.y1),
                at(&img, mid(0), p.y0 - 1)
            ),
            (c, c, INK)
        );
        assert!((p.y0..=p.y1).all(|y| at(&img, mid(1), y) != c) && at(&img, mid(1), p.y1) == WHITE);
        let half = (p.y0..=p.y1).filter(|&y| at(&img, mid(2), y) == c).count() as f64;
        assert!((half - (p.y1 - p.y0 + 1) as f64 / 2.0).abs() <= 1.0);
        assert!(
            col(0).1 <= col(1).0
                && at(&img, col(0).1, p.y1) == WHITE
                && at(&img, col(0).1 - 1, p.y1) == c
        );
    }

    #[test]
    fn png_round_trip() {
        let groups = vec![
            series("a", vec![(0.0, 1.0), (2.0, 3.0)]),
            series("b", vec![(1.0, -1.0)]),
        ];
        let img = ScatterChart {
            title: "PCA".into(),
            groups,
            connect: true,
            ..Default::default()
        }
        .render(120, 90);
        let mut reader = png::Decoder::new(std::io::Cursor::new(img.encode_png()))
            .read_info()
            .expect("valid png");
        let mut buf = vec![0; reader.output_buffer_size().expect("small image")];
        let info = reader.next_frame(&mut buf).expect("one frame");
        assert_eq!(
            (info.width, info.height, info.color_type, info.bit_depth),
            (120, 90, png::ColorType::Rgb, png::BitDepth::Eight)
        );
        assert!(buf[..info.buffer_size()] == img.rgb[..]);
        assert!(Image::new(0, 5).encode_png().is_empty());
    }

    #[test]
    fn non_finite_points_are_skipped() {
        let clean = diagonal(vec![(0.0, 0.0), (1.0, 1.0)]);
        let dirty = diagonal(vec![
            (0.0, 0.0),
            (f64::NAN, 5.0),
            (0.5, f64::INFINITY),
            (1.0, 1.0),
            (-9.0, f64::NAN),
        ]);
        let (a, b) = (
            clean.xy().frame(200, 150, false),
            dirty.xy().frame(200, 150, false),
        );
        assert_eq!((a.x, a.y, a.plot), (b.x, b.y, b.plot));
        // The skipped points split the line, leaving two isolated points drawn as markers.
        let img = dirty.render(200, 150);
        assert!(
            at(&img, px(b.x.map(0.0)) - 2, px(b.y.map(0.0))) == PALETTE[0]
                && at(&img, px(b.x.map(0.5)), px(b.y.map(0.5))) == WHITE
        );
        let mut log = dirty.clone();
        log.log_y = true;
        log.series[0].points.push((0.5, -3.0));
        let f = log.xy().frame(200, 150, false);
        assert_eq!((f.y.lo, f.y.hi, f.x.lo, f.x.hi), (1.0, 10.0, 0.9, 1.1));
        let nan_bars = bars(
            &["a"],
            vec![("s", vec![f64::NAN, 2.0, f64::INFINITY])],
            None,
        );
        assert_eq!(nan_bars.frame(200, 150, false).0.y.hi, 2.0 * 1.05);
        let scatter = ScatterChart {
            groups: vec![series("g", vec![(f64::NAN, 1.0), (1.0, 2.0), (3.0, 4.0)])],
            ..Default::default()
        };
        assert_eq!(scatter.xy().frame(200, 150, false).x.lo, 0.9);
        let _ = (
            log.render(200, 150),
            nan_bars.render(200, 150),
            scatter.render(200, 150),
        );
    }

    #[test]
    fn degenerate_inputs_render() {
        let single = diagonal(vec![(3.0, 4.0)]);
        let f = single.xy().frame(200, 150, false);
        assert_eq!((f.x.lo, f.x.hi, f.y.lo, f.y.hi), (2.7, 3.3, 3.6, 4.4));
        assert_eq!(
            at(&single.render(200, 150), px(f.x.map(3.0)), px(f.y.map(4.0))),
            PALETTE[0]
        );
        let flat = diagonal(vec![(0.0, 0.0), (1.0, 0.0)])
            .xy()
            .frame(200, 150, false);
        let empty = LineChart {
            series: vec![Series::default()],
            ..Default::default()
        };
        assert_eq!(
            (
                flat.y.lo,
                flat.y.hi,
                empty.xy().frame(200, 150, false).x.lo,
                empty.xy().frame(200, 150, false).x.hi
            ),
            (-1.0, 1.0, 0.0, 1.0)
        );
        for (w, h) in [(200, 150), (10, 10), (1, 1)] {
            assert_eq!(empty.render(w, h).rgb.len(), (w * h * 3) as usize);
            let _ = (
                diagonal(unit_diagonal()).render(w, h),
                BarChart::default().render(w, h),
                ScatterChart::default().render(w, h),
            );
        }
        let negative = bars(&["a", "b"], vec![("s", vec![-2.0, 1.0])], None);
        assert_eq!(
            (
                negative.frame(200, 150, false).0.y.lo,
                negative.frame(200, 150, false).0.y.hi
            ),
            (-2.1, 1.05)
        );
        let _ = negative.render(200, 150);
        assert!(BarChart::default().render(0, 0).rgb.is_empty());
    }

    #[test]
    fn scatter_groups_use_the_palette_and_legend() {
        let groups = (0..3)
            .map(|g| {
                series(
                    &format!("group {g}"),
                    vec![(g as f64, g as f64), (g as f64 + 0.3, 0.0)],
                )
            })
            .collect();
        let chart = ScatterChart {
            groups,
            ..Default::default()
        };
        let (img, f) = (chart.render(320, 240), chart.xy().frame(320, 240, false));
        assert_eq!(
            (
                at(&img, px(f.x.map(2.3)), px(f.y.map(0.0))),
                at(&img, px(f.x.map(1.0)), px(f.y.map(1.0)))
            ),
            (PALETTE[2], PALETTE[1])
        );
        // Two discs of 29 pixels and a 14x8 legend swatch per group.
        assert!((0..3)
            .all(|g| img.rgb.chunks(3).filter(|p| *p == PALETTE[g]).count() >= 2 * 29 + 14 * 8));
        let many = ScatterChart {
            groups: (0..12)
                .map(|g| series(&format!("g{g}"), vec![(g as f64, 0.0)]))
                .collect(),
            ..Default::default()
        };
        let (f, legend, img) = (
            many.xy().frame(400, 300, false),
            many.xy().legend(400),
            many.render(400, 300),
        );
        assert!(f.outside && legend.outside && f.plot.x1 < 400 - legend.w);
        assert_eq!(
            at(&img, f.plot.x1 + 12 + 10, f.plot.y0 + 4 + 12 * 11),
            PALETTE[11]
        );
    }

    #[test]
    fn crowded_category_labels() {
        assert_eq!(
            (fit("locomotion", 5), fit("run", 5), fit("abc", 0)),
            ("loco.".to_string(), "run".to_string(), String::new())
        );
        let names: Vec<String> = (0..12).map(|i| format!("category_{i}")).collect();
        let chart = bars(
            &names.iter().map(|s| s.as_str()).collect::<Vec<_>>(),
            vec![("a", vec![1.0; 12]), ("b", vec![2.0; 12])],
            None,
        );
        assert_eq!(
            (
                chart.frame(400, 300, false).1,
                bars(&["a", "b"], vec![("a", vec![1.0, 2.0])], None)
                    .frame(400, 300, false)
                    .1
            ),
            (2, 1)
        );
        // Bars fill every corner of the plot: the legend moves right of it rather than hide them.
        let (img, f) = (chart.render(400, 300), chart.frame(400, 300, true).0);
        assert!(!chart.legend(400).outside && chart.legend(400).can_move(400) && f.outside);
        assert_eq!(
            (
                at(&img, f.plot.x1 + 12 + 10, f.plot.y0 + 4),
                at(&img, f.plot.x1 + 12 + 10, f.plot.y0 + 16)
            ),
            (PALETTE[0], PALETTE[1])
        );
        let (l, r) = chart.bar_columns(&f.x, 11, 1);
        assert_eq!(at(&img, (l + r) / 2, f.plot.y0 + 20), PALETTE[1]);
    }

    #[test]
    fn write_png_replaces_atomically() {
        let dir = std::env::temp_dir().join(format!("plot-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let (path, img) = (
            dir.join("chart.png"),
            diagonal(unit_diagonal()).render(64, 48),
        );
        write_png(&path, &Image::new(3, 3)).expect("first write");
        write_png(&path, &img).expect("overwrite");
        assert_eq!(std::fs::read(&path).expect("read"), img.encode_png());
        assert!(write_png(&path, &Image::new(0, 0)).is_err());
        // Nothing but the chart is left in the folder (no temporary file).
        let names: Vec<String> = std::fs::read_dir(&dir)
            .expect("list")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["chart.png".to_string()]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
