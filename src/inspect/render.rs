//! A tiny rasterizer for point clouds: an RGB image, orthographic panels (top: x right, y up;
//! side: x right, z up, seen from -y), 2 px points, crosses, lines, a frame with ticks, digits,
//! and PNG encoding. No fonts, no anti-aliasing: the figure only has to be readable.
//!
//! Pixel convention: pixel (i, j) covers the continuous square [i, i+1) x [j, j+1), so the
//! centre of a W x H image is the point (W/2, H/2), a corner between pixels when W, H are even.

use std::io::Write;

/// An 8-bit sRGB colour.
pub type Rgb = [u8; 3];

pub const WHITE: Rgb = [255, 255, 255];
pub const BLACK: Rgb = [0, 0, 0];
/// Panel background and the figure's background around the panels.
pub const PANEL_BG: Rgb = [250, 250, 250];
pub const FIGURE_BG: Rgb = [206, 206, 210];
pub const FRAME_LINE: Rgb = [120, 120, 120];
/// The lines through 0 (base or canonical origin planes).
pub const ZERO_LINE: Rgb = [215, 215, 225];
/// Canonical frame axes x, y, z.
pub const AXIS_COLORS: [Rgb; 3] = [[220, 30, 30], [20, 160, 40], [30, 70, 230]];

/// A row-major RGB image.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    width: u32,
    height: u32,
    pixels: Vec<Rgb>,
}

impl Image {
    /// A `width` x `height` image filled with `bg`. Callers bound the size (see
    /// [`MAX_IMAGE_PIXELS`]); the product is computed in usize and saturates.
    pub fn new(width: u32, height: u32, bg: Rgb) -> Image {
        let n = (width as usize).saturating_mul(height as usize);
        Image {
            width,
            height,
            pixels: vec![bg; n],
        }
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// The pixel at (x, y), `None` outside.
    pub fn get(&self, x: i64, y: i64) -> Option<Rgb> {
        self.index(x, y).and_then(|i| self.pixels.get(i).copied())
    }

    /// Sets a pixel; outside the image it is clipped.
    pub fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if let Some(p) = self.index(x, y).and_then(|i| self.pixels.get_mut(i)) {
            *p = c;
        }
    }

    fn index(&self, x: i64, y: i64) -> Option<usize> {
        if x < 0 || y < 0 || x >= i64::from(self.width) || y >= i64::from(self.height) {
            return None;
        }
        usize::try_from(y * i64::from(self.width) + x).ok()
    }

    /// Fills the rectangle [x0, x0+w) x [y0, y0+h) (clipped).
    pub fn fill_rect(&mut self, x0: i64, y0: i64, w: i64, h: i64, c: Rgb) {
        for y in y0..y0.saturating_add(h) {
            for x in x0..x0.saturating_add(w) {
                self.put(x, y, c);
            }
        }
    }

    /// Copies `src` with its top-left corner at (x0, y0) (clipped).
    pub fn blit(&mut self, src: &Image, x0: i64, y0: i64) {
        for y in 0..i64::from(src.height) {
            for x in 0..i64::from(src.width) {
                if let Some(c) = src.get(x, y) {
                    self.put(x0 + x, y0 + y, c);
                }
            }
        }
    }

    /// A 2 x 2 px dot centred on the continuous position (fx, fy): the pixels whose centres
    /// lie within 1 px of it along each axis (non-finite positions draw nothing).
    pub fn dot(&mut self, fx: f64, fy: f64, c: Rgb) {
        self.square(fx, fy, 2, c);
    }

    /// An `s` x `s` px square centred on (fx, fy).
    pub fn square(&mut self, fx: f64, fy: f64, s: u32, c: Rgb) {
        if !(fx.is_finite() && fy.is_finite()) || fx.abs() > 1e9 || fy.abs() > 1e9 {
            return;
        }
        let half = f64::from(s) / 2.0;
        let x0 = (fx - half - 0.5).ceil() as i64;
        let y0 = (fy - half - 0.5).ceil() as i64;
        self.fill_rect(x0, y0, i64::from(s), i64::from(s), c);
    }

    /// A line of width `w` px from (x0, y0) to (x1, y1) (continuous positions).
    pub fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), w: u32, c: Rgb) {
        let finite = [x0, y0, x1, y1]
            .iter()
            .all(|v| v.is_finite() && v.abs() < 1e6);
        if !finite {
            return;
        }
        let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as u64).max(1);
        for k in 0..=steps {
            let t = k as f64 / steps as f64;
            self.square(x0 + (x1 - x0) * t, y0 + (y1 - y0) * t, w, c);
        }
    }

    /// A `+` of arm `arm` px and width 2 px with a 1 px white outline, so it shows on any
    /// point colour.
    pub fn cross(&mut self, fx: f64, fy: f64, arm: f64, c: Rgb) {
        for (w, col) in [(4, WHITE), (2, c)] {
            self.line((fx - arm, fy), (fx + arm, fy), w, col);
            self.line((fx, fy - arm), (fx, fy + arm), w, col);
        }
    }

    /// Draws the decimal digits of `n` with the top-left corner at (x0, y0), each glyph 3 x 5
    /// cells of `scale` px.
    pub fn number(&mut self, n: u64, x0: i64, y0: i64, scale: u32, c: Rgb) {
        let s = i64::from(scale.max(1));
        for (k, ch) in n.to_string().bytes().enumerate() {
            let glyph = DIGITS
                .get(usize::from(ch.saturating_sub(b'0')))
                .copied()
                .unwrap_or(0);
            let gx = x0 + (k as i64) * 4 * s;
            for row in 0..5i64 {
                for col in 0..3i64 {
                    if glyph >> (14 - (row * 3 + col)) & 1 == 1 {
                        self.fill_rect(gx + col * s, y0 + row * s, s, s, c);
                    }
                }
            }
        }
    }

    /// The raw RGB bytes, row-major.
    pub fn to_bytes(&self) -> Vec<u8> {
        self.pixels.iter().flatten().copied().collect()
    }

    /// Encodes the image as an 8-bit RGB PNG into `w`.
    pub fn write_png<W: Write>(&self, w: W) -> Result<(), png::EncodingError> {
        write_rgb_png(w, self.width, self.height, &self.to_bytes())
    }
}

/// Encodes `rgb` (row-major 8-bit RGB, `width` x `height`) as a PNG into `w`.
pub fn write_rgb_png<W: Write>(
    w: W,
    width: u32,
    height: u32,
    rgb: &[u8],
) -> Result<(), png::EncodingError> {
    let mut enc = png::Encoder::new(w, width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()
}

/// The largest figure canopy draws (64 Mpx, 192 MB of RGB).
pub const MAX_IMAGE_PIXELS: u64 = 64 * 1024 * 1024;

/// 3 x 5 bitmaps of 0-9, row-major from the top-left, bit 14 first.
const DIGITS: [u16; 10] = [
    0b111_101_101_101_111,
    0b010_110_010_010_111,
    0b111_001_111_100_111,
    0b111_001_111_001_111,
    0b101_101_111_001_001,
    0b111_100_111_001_111,
    0b111_100_111_101_111,
    0b111_001_010_010_010,
    0b111_101_111_101_111,
    0b111_101_111_001_111,
];

/// Which orthographic projection a panel shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// Looking down -z: x to the right, y up.
    Top,
    /// Looking along +y (from the -y side): x to the right, z up.
    Side,
}

impl View {
    /// The (right, up) coordinates of a point.
    pub fn plane(self, p: [f64; 3]) -> (f64, f64) {
        match self {
            View::Top => (p[0], p[1]),
            View::Side => (p[0], p[2]),
        }
    }

    /// Depth towards the viewer (larger is nearer, drawn later): z seen from above, -y seen
    /// from the -y side.
    pub fn nearness(self, p: [f64; 3]) -> f64 {
        match self {
            View::Top => p[2],
            View::Side => -p[1],
        }
    }
}

/// A square panel of `size` px showing the cube `center` +- `half` metres (equal scale on both
/// axes, so top and side views of one box are comparable), with a `margin` px border.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    pub view: View,
    pub center: [f64; 3],
    pub half: f64,
    pub size: u32,
    pub margin: u32,
}

impl Projection {
    /// Pixels per metre.
    pub fn scale(&self) -> f64 {
        let inner = f64::from(self.size) - 2.0 * f64::from(self.margin);
        inner.max(1.0) / (2.0 * self.half.max(f64::MIN_POSITIVE))
    }

    /// The continuous pixel position of a point: the box centre maps to the panel centre.
    pub fn to_pixel(&self, p: [f64; 3]) -> (f64, f64) {
        let (u, v) = self.view.plane(p);
        let (cu, cv) = self.view.plane(self.center);
        let mid = f64::from(self.size) / 2.0;
        let k = self.scale();
        (mid + (u - cu) * k, mid - (v - cv) * k)
    }

    /// The metre range shown along the panel's (right, up) axes inside the margin.
    pub fn ranges(&self) -> ((f64, f64), (f64, f64)) {
        let (cu, cv) = self.view.plane(self.center);
        let h = self.half;
        ((cu - h, cu + h), (cv - h, cv + h))
    }
}

/// How points are coloured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Coloring<'a> {
    /// By z through the colour map, `lo` -> `hi` (metres).
    Height { lo: f64, hi: f64 },
    /// The stored per-point colours (same order as the points).
    Stored(&'a [Rgb]),
}

/// A blue -> teal -> green -> yellow map (viridis-like; readable on a light background).
pub fn colormap(t: f64) -> Rgb {
    const STOPS: [Rgb; 5] = [
        [68, 1, 84],
        [59, 82, 139],
        [33, 145, 140],
        [94, 201, 98],
        [230, 205, 30],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let mix = |k: usize| (f64::from(a[k]) + (f64::from(b[k]) - f64::from(a[k])) * f).round() as u8;
    [mix(0), mix(1), mix(2)]
}

/// A blank panel: background, the zero lines that fall inside, the view key, the frame and
/// ticks every [`tick_step`] metres.
pub fn blank_panel(proj: &Projection) -> Image {
    let s = proj.size;
    let mut img = Image::new(s, s, PANEL_BG);
    let ((u0, u1), (v0, v1)) = proj.ranges();
    let m = f64::from(proj.margin);
    let end = f64::from(s) - m;
    let (cx, cy) = proj.to_pixel(proj.center);
    let k = proj.scale();
    // Pixel position along each axis of a value u (right) or v (up).
    let px = |u: f64| cx + (u - proj.view.plane(proj.center).0) * k;
    let py = |v: f64| cy - (v - proj.view.plane(proj.center).1) * k;
    if u0 <= 0.0 && 0.0 <= u1 {
        img.line((px(0.0), m), (px(0.0), end), 1, ZERO_LINE);
    }
    if v0 <= 0.0 && 0.0 <= v1 {
        img.line((m, py(0.0)), (end, py(0.0)), 1, ZERO_LINE);
    }
    // Frame: the margin's inner edge.
    let lo = m - 0.5;
    let hi = end + 0.5;
    for (a, b) in [
        ((lo, lo), (hi, lo)),
        ((hi, lo), (hi, hi)),
        ((hi, hi), (lo, hi)),
        ((lo, hi), (lo, lo)),
    ] {
        img.line(a, b, 1, FRAME_LINE);
    }
    // View key in the lower-left corner: an arm along each screen axis in the colour of the
    // world axis it shows (x red; up: y green from the top, z blue from the side).
    let up = match proj.view {
        View::Top => AXIS_COLORS[1],
        View::Side => AXIS_COLORS[2],
    };
    let key = (m + KEY_INSET, end - KEY_INSET);
    img.line(key, (key.0 + KEY_ARM, key.1), 2, AXIS_COLORS[0]);
    img.line(key, (key.0, key.1 - KEY_ARM), 2, up);
    let step = tick_step(2.0 * proj.half);
    let tick = 4.0;
    for t in ticks(u0, u1, step) {
        let x = px(t);
        img.line((x, lo), (x, lo + tick), 1, FRAME_LINE);
        img.line((x, hi - tick), (x, hi), 1, FRAME_LINE);
    }
    for t in ticks(v0, v1, step) {
        let y = py(t);
        img.line((lo, y), (lo + tick, y), 1, FRAME_LINE);
        img.line((hi - tick, y), (hi, y), 1, FRAME_LINE);
    }
    img
}

/// Offset of the view key's corner from the plot area's lower-left corner, and its arm length
/// (px).
pub const KEY_INSET: f64 = 8.0;
pub const KEY_ARM: f64 = 14.0;

/// A round tick spacing (1, 2 or 5 x 10^k m) giving at most 10 ticks over `span` metres.
pub fn tick_step(span: f64) -> f64 {
    if !(span.is_finite() && span > 0.0) {
        return 1.0;
    }
    let raw = span / 10.0;
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * p)
}

/// Multiples of `step` inside [lo, hi].
pub fn ticks(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite() && step > 0.0) || (hi - lo) / step > 1000.0 {
        return Vec::new();
    }
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// Draws `points` (x, y, z) into a panel, far points first. Non-finite points are skipped.
pub fn draw_points(img: &mut Image, proj: &Projection, points: &[[f32; 3]], coloring: Coloring) {
    let mut order: Vec<(f64, usize)> = points
        .iter()
        .enumerate()
        .filter(|(_, p)| p.iter().all(|v| v.is_finite()))
        .map(|(i, p)| (proj.view.nearness(widen(*p)), i))
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    for (_, i) in order {
        let Some(p) = points.get(i) else { continue };
        let p = widen(*p);
        let c = match coloring {
            Coloring::Height { lo, hi } => {
                let span = hi - lo;
                colormap(if span > 0.0 { (p[2] - lo) / span } else { 0.5 })
            }
            Coloring::Stored(colors) => colors.get(i).copied().unwrap_or(BLACK),
        };
        let (x, y) = proj.to_pixel(p);
        img.dot(x, y, c);
    }
}

/// Draws a frame (origin + the three axis directions, `length` metres each, as the columns of
/// the row-major `rotation`) with a black origin square.
pub fn draw_frame(
    img: &mut Image,
    proj: &Projection,
    origin: [f64; 3],
    rotation: [f64; 9],
    length: f64,
) {
    let o = proj.to_pixel(origin);
    for (axis, color) in AXIS_COLORS.iter().enumerate() {
        let d = [rotation[axis], rotation[3 + axis], rotation[6 + axis]];
        let tip = [
            origin[0] + d[0] * length,
            origin[1] + d[1] * length,
            origin[2] + d[2] * length,
        ];
        img.line(o, proj.to_pixel(tip), 2, *color);
    }
    img.square(o.0, o.1, 5, BLACK);
}

fn widen(p: [f32; 3]) -> [f64; 3] {
    p.map(f64::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digits_have_distinct_bitmaps() {
        let mut seen = std::collections::BTreeSet::new();
        for d in DIGITS {
            assert!(seen.insert(d));
            assert!(d < 1 << 15);
        }
    }

    #[test]
    fn tick_steps_are_round() {
        assert_eq!(tick_step(1.0), 0.1);
        assert_eq!(tick_step(0.9), 0.1);
        assert_eq!(tick_step(1.5), 0.2);
        assert_eq!(tick_step(3.0), 0.5);
        assert_eq!(ticks(-0.25, 0.25, 0.1).len(), 5);
    }

    #[test]
    fn colormap_ends() {
        assert_eq!(colormap(0.0), [68, 1, 84]);
        assert_eq!(colormap(1.0), [230, 205, 30]);
        assert_eq!(colormap(f64::NAN), [68, 1, 84]);
    }
}
