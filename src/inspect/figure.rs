//! The episode figure (the paper's "Canonical pose visualization"): one row per chosen frame;
//! columns raw top, raw side, then (when the dataset has `canonical.points`) canonical top and
//! canonical side.
//!
//! Raw panels share one box over the whole episode (every point, EE position and canonical
//! origin of every frame), so motion between rows is visible; canonical panels are centred at
//! 0 with one half-size over the episode. Raw panels mark the EE position
//! (`observation.state[0..3]`) with a black cross and the canonical frame T_t (origin
//! `canonical.translation`, axes the columns of `canonical.rotation`: x red, y green, z blue);
//! canonical panels mark the canonical EE position (`canonical.state[0..3]`) and the identity
//! frame at 0. The frame number is drawn left of each row; a grey bar tops the raw columns, a
//! blue bar the canonical ones.

use std::path::Path;

use arrow::array::RecordBatch;
use arrow::datatypes::{DataType, Float32Type, UInt8Type};

use super::render::{
    BLACK, Coloring, FIGURE_BG, Image, MAX_IMAGE_PIXELS, Projection, Rgb, View, blank_panel,
    draw_frame, draw_points,
};
use super::{InspectError, Result};
use crate::canon::columns::{
    COL_CANONICAL_POINTS, COL_CANONICAL_STATE, COL_ROTATION, COL_TRANSLATION,
};
use crate::dataset::Dataset;
use crate::dataset::atomic::write_atomic;
use crate::dataset::frames::flat_values;
use crate::dataset::schema::{COL_COLORS, COL_POINTS, COL_STATE, leaf_and_shape};

/// How points are coloured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ColorMode {
    /// Stored colours when the dataset has `observation.colors`, else height.
    #[default]
    Auto,
    /// By z (raw: base-frame z; canonical: canonical z).
    Height,
    /// `observation.colors` (canonical points keep the raw points' order, so the same colours).
    Stored,
}

/// What to draw.
#[derive(Debug, Clone, PartialEq)]
pub struct FigureOptions {
    /// Frame numbers inside the episode; `None`: first, middle and last.
    pub frames: Option<Vec<usize>>,
    pub color: ColorMode,
    /// Side of one square panel, px.
    pub panel: u32,
}

impl Default for FigureOptions {
    fn default() -> Self {
        FigureOptions {
            frames: None,
            color: ColorMode::Auto,
            panel: DEFAULT_PANEL,
        }
    }
}

pub const DEFAULT_PANEL: u32 = 280;
pub const MIN_PANEL: u32 = 64;
pub const MAX_PANEL: u32 = 2048;
/// Most rows (frames) in one figure.
pub const MAX_ROWS: usize = 64;
/// Blank border inside a panel, px (the frame line sits on its inner edge).
pub const PANEL_MARGIN: u32 = 10;
const GAP: u32 = 6;
const GROUP_GAP: u32 = 18;
const LABEL_W: u32 = 44;
const HEADER_H: u32 = 12;
const RAW_BAR: Rgb = [110, 110, 110];
const CANON_BAR: Rgb = [60, 110, 190];
/// Boxes are this much larger than the drawn content.
const PAD: f64 = 1.08;
/// Smallest half-size of a box (a single point or an all-equal cloud), m.
const MIN_HALF: f64 = 0.05;
/// Drawn axis length, as a fraction of the panel box's half-size.
const AXIS_FRACTION: f64 = 0.3;

/// One episode's clouds, decoded from its rows.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeClouds {
    pub episode: usize,
    pub n_points: usize,
    /// frames x n_points, base frame.
    pub points: Vec<[f32; 3]>,
    pub colors: Option<Vec<Rgb>>,
    /// `observation.state[0..3]` per frame.
    pub ee: Vec<[f32; 3]>,
    pub canonical: Option<CanonicalClouds>,
}

/// The canon stage's columns of one episode.
#[derive(Debug, Clone, PartialEq)]
pub struct CanonicalClouds {
    /// frames x n_points.
    pub points: Vec<[f32; 3]>,
    /// `canonical.state[0..3]` per frame.
    pub ee: Vec<[f32; 3]>,
    /// Row-major R_t per frame.
    pub rotation: Vec<[f32; 9]>,
    pub translation: Vec<[f32; 3]>,
}

/// A float column's flat values and its shape (`None` when the batch lacks it).
fn floats<'a>(
    batch: &'a RecordBatch,
    name: &str,
    ctx: &str,
) -> Result<Option<(&'a [f32], Vec<usize>)>> {
    let Some(col) = batch.column_by_name(name) else {
        return Ok(None);
    };
    let dims = list_dims(col.data_type());
    let v = flat_values::<Float32Type>(col, name, &dims, ctx)?;
    Ok(Some((v, dims)))
}

/// The fixed-size-list sizes of a column type, outermost first (empty for a scalar).
fn list_dims(dt: &DataType) -> Vec<usize> {
    match dt {
        DataType::FixedSizeList(..) => leaf_and_shape(dt).map(|(_, s)| s).unwrap_or_default(),
        _ => Vec::new(),
    }
}

fn triples(v: &[f32]) -> Vec<[f32; 3]> {
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

/// The first three values of each row of a `[d]` column (d >= 3).
fn heads(v: &[f32], d: usize) -> Vec<[f32; 3]> {
    v.chunks_exact(d.max(1))
        .filter_map(|c| c.get(..3).map(|h| [h[0], h[1], h[2]]))
        .collect()
}

impl EpisodeClouds {
    /// Decodes the columns the figure needs; an episode without rows is an error naming it.
    pub fn from_batch(batch: &RecordBatch, episode: usize, root: &Path) -> Result<EpisodeClouds> {
        let rows = batch.num_rows();
        if rows == 0 {
            return Err(InspectError::EmptyEpisode {
                root: root.to_path_buf(),
                episode,
            });
        }
        let ctx = format!("{}: episode {episode}", root.display());
        let bad = |reason: String| InspectError::Episode { episode, reason };
        let (raw, dims) =
            floats(batch, COL_POINTS, &ctx)?.ok_or_else(|| bad(format!("no `{COL_POINTS}`")))?;
        let n = match dims.as_slice() {
            [n, 3] if *n > 0 => *n,
            d => {
                return Err(bad(format!(
                    "`{COL_POINTS}` has shape {d:?}, expected [N, 3]"
                )));
            }
        };
        let colors = match batch.column_by_name(COL_COLORS) {
            Some(c) => Some(
                flat_values::<UInt8Type>(c, COL_COLORS, &[n, 3], &ctx)?
                    .chunks_exact(3)
                    .map(|c| [c[0], c[1], c[2]])
                    .collect(),
            ),
            None => None,
        };
        let ee = state_heads(batch, COL_STATE, &ctx, episode)?;
        let canonical = match floats(batch, COL_CANONICAL_POINTS, &ctx)? {
            None => None,
            Some((cp, cdims)) => {
                if cdims != dims {
                    return Err(bad(format!(
                        "`{COL_CANONICAL_POINTS}` has shape {cdims:?}, `{COL_POINTS}` {dims:?}"
                    )));
                }
                let (rot, rdims) = floats(batch, COL_ROTATION, &ctx)?
                    .ok_or_else(|| bad(format!("no `{COL_ROTATION}`")))?;
                let (tr, tdims) = floats(batch, COL_TRANSLATION, &ctx)?
                    .ok_or_else(|| bad(format!("no `{COL_TRANSLATION}`")))?;
                if rdims != [9] || tdims != [3] {
                    return Err(bad(format!(
                        "`{COL_ROTATION}` shape {rdims:?} / `{COL_TRANSLATION}` shape {tdims:?}, \
                         expected [9] / [3]"
                    )));
                }
                Some(CanonicalClouds {
                    points: triples(cp),
                    ee: state_heads(batch, COL_CANONICAL_STATE, &ctx, episode)?,
                    rotation: rot
                        .chunks_exact(9)
                        .map(|c| std::array::from_fn(|i| c[i]))
                        .collect(),
                    translation: triples(tr),
                })
            }
        };
        Ok(EpisodeClouds {
            episode,
            n_points: n,
            points: triples(raw),
            colors,
            ee,
            canonical,
        })
    }

    /// Frames in the episode.
    pub fn len(&self) -> usize {
        self.ee.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ee.is_empty()
    }

    /// Frame `f`'s raw cloud (empty past the end).
    pub fn frame_points(&self, f: usize) -> &[[f32; 3]] {
        slice_frame(&self.points, f, self.n_points)
    }

    fn frame_colors(&self, f: usize) -> Option<&[Rgb]> {
        self.colors
            .as_deref()
            .map(|c| slice_frame(c, f, self.n_points))
    }

    /// Checks that every per-frame table has this episode's frame count (a hand-built value
    /// could disagree; a decoded one never does).
    fn check(&self) -> Result<()> {
        let rows = self.len();
        let bad = |what: &str, got: usize, want: usize| InspectError::Episode {
            episode: self.episode,
            reason: format!("{what}: {got} values, expected {want}"),
        };
        let want = rows.saturating_mul(self.n_points);
        if self.points.len() != want {
            return Err(bad("points", self.points.len(), want));
        }
        if let Some(c) = &self.colors
            && c.len() != want
        {
            return Err(bad("colors", c.len(), want));
        }
        if let Some(c) = &self.canonical {
            for (what, got, w) in [
                ("canonical points", c.points.len(), want),
                ("canonical state", c.ee.len(), rows),
                ("canonical rotation", c.rotation.len(), rows),
                ("canonical translation", c.translation.len(), rows),
            ] {
                if got != w {
                    return Err(bad(what, got, w));
                }
            }
        }
        Ok(())
    }
}

fn slice_frame<T>(v: &[T], f: usize, n: usize) -> &[T] {
    let start = f.saturating_mul(n);
    v.get(start..start.saturating_add(n)).unwrap_or_default()
}

fn state_heads(
    batch: &RecordBatch,
    name: &str,
    ctx: &str,
    episode: usize,
) -> Result<Vec<[f32; 3]>> {
    let (v, dims) = floats(batch, name, ctx)?.ok_or_else(|| InspectError::Episode {
        episode,
        reason: format!("no `{name}`"),
    })?;
    match dims.as_slice() {
        [d] if *d >= 3 => Ok(heads(v, *d)),
        d => Err(InspectError::Episode {
            episode,
            reason: format!("`{name}` has shape {d:?}, expected [D >= 3]"),
        }),
    }
}

/// First, middle and last frame of an episode of `len` frames (fewer when they coincide).
pub fn default_frames(len: usize) -> Vec<usize> {
    let mut v = vec![0, len.saturating_sub(1) / 2, len.saturating_sub(1)];
    v.dedup();
    v
}

/// A drawn figure and how it was laid out.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    pub image: Image,
    pub episode: usize,
    /// The frame of each row.
    pub frames: Vec<usize>,
    /// Whether canonical columns were drawn.
    pub canonical: bool,
    /// The colouring used (never `Auto`).
    pub color: ColorMode,
    /// The raw panels' box (centre, half-size in m) and the canonical panels' half-size.
    pub raw_center: [f64; 3],
    pub raw_half: f64,
    pub canonical_half: Option<f64>,
    pub panel: u32,
}

impl Figure {
    /// Top-left pixel of the panel in `row`, `col` (0 raw top, 1 raw side, 2 canonical top,
    /// 3 canonical side).
    pub fn panel_origin(&self, row: usize, col: usize) -> (u32, u32) {
        panel_origin(self.panel, row, col)
    }
}

fn panel_origin(panel: u32, row: usize, col: usize) -> (u32, u32) {
    let col = u32::try_from(col).unwrap_or(u32::MAX);
    let row = u32::try_from(row).unwrap_or(u32::MAX);
    let group = if col >= 2 { GROUP_GAP } else { 0 };
    let x = LABEL_W
        .saturating_add(col.saturating_mul(panel.saturating_add(GAP)))
        .saturating_add(group);
    let y = HEADER_H.saturating_add(row.saturating_mul(panel.saturating_add(GAP)));
    (x, y)
}

/// Reads episode `episode` of `ds` and draws its figure.
pub fn episode_figure(ds: &Dataset, episode: usize, opts: &FigureOptions) -> Result<Figure> {
    let total = ds.episodes().len();
    if episode >= total {
        return Err(InspectError::NoSuchEpisode {
            root: ds.root().to_path_buf(),
            episode,
            total,
        });
    }
    let batch = ds.read_episode(episode)?;
    let clouds = EpisodeClouds::from_batch(&batch, episode, ds.root())?;
    render_figure(&clouds, opts)
}

/// Min and max per axis of finite points (`None` when there are none).
fn extent<'a>(points: impl Iterator<Item = &'a [f32; 3]>) -> Option<([f64; 3], [f64; 3])> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut any = false;
    for p in points.filter(|p| p.iter().all(|v| v.is_finite())) {
        any = true;
        for k in 0..3 {
            lo[k] = lo[k].min(f64::from(p[k]));
            hi[k] = hi[k].max(f64::from(p[k]));
        }
    }
    any.then_some((lo, hi))
}

/// The rows and colouring asked for, checked against the episode.
fn check_request(clouds: &EpisodeClouds, opts: &FigureOptions) -> Result<(Vec<usize>, ColorMode)> {
    let episode = clouds.episode;
    if clouds.is_empty() {
        return Err(InspectError::Episode {
            episode,
            reason: "no frames".into(),
        });
    }
    clouds.check()?;
    if !(MIN_PANEL..=MAX_PANEL).contains(&opts.panel) {
        return Err(InspectError::Option {
            key: "panel",
            reason: format!("{} px, expected {MIN_PANEL}..={MAX_PANEL}", opts.panel),
        });
    }
    let frames = match &opts.frames {
        None => default_frames(clouds.len()),
        Some(f) if f.is_empty() => {
            return Err(InspectError::Option {
                key: "frames",
                reason: "no frames given".into(),
            });
        }
        Some(f) => f.clone(),
    };
    if frames.len() > MAX_ROWS {
        return Err(InspectError::Option {
            key: "frames",
            reason: format!("{} frames, at most {MAX_ROWS} fit one figure", frames.len()),
        });
    }
    if let Some(&frame) = frames.iter().find(|&&f| f >= clouds.len()) {
        return Err(InspectError::NoSuchFrame {
            episode,
            frame,
            length: clouds.len(),
        });
    }
    let color = match (opts.color, clouds.colors.is_some()) {
        (ColorMode::Auto, true) | (ColorMode::Stored, true) => ColorMode::Stored,
        (ColorMode::Auto, false) | (ColorMode::Height, _) => ColorMode::Height,
        (ColorMode::Stored, false) => {
            return Err(InspectError::Option {
                key: "color",
                reason: format!("episode {episode} has no `{COL_COLORS}`"),
            });
        }
    };
    Ok((frames, color))
}

/// The panels' boxes, over the whole episode (so motion between rows is visible).
struct Boxes {
    raw_center: [f64; 3],
    raw_half: f64,
    /// z range of the raw points (height colouring).
    raw_z: Option<(f64, f64)>,
    canonical_half: Option<f64>,
    canon_z: Option<(f64, f64)>,
}

impl Boxes {
    fn of(clouds: &EpisodeClouds) -> Result<Boxes> {
        // The raw box: everything drawn in raw panels.
        let canon = clouds.canonical.as_ref();
        let origins = canon.map(|c| c.translation.as_slice()).unwrap_or_default();
        let (lo, hi) =
            extent(clouds.points.iter().chain(&clouds.ee).chain(origins)).ok_or_else(|| {
                InspectError::Episode {
                    episode: clouds.episode,
                    reason: "no finite point".into(),
                }
            })?;
        let canonical_half = canon.map(|c| {
            c.points
                .iter()
                .chain(&c.ee)
                .flatten()
                .filter(|v| v.is_finite())
                .fold(0.0f64, |m, v| m.max(f64::from(v.abs())))
                .max(MIN_HALF / PAD)
                * PAD
        });
        Ok(Boxes {
            raw_center: std::array::from_fn(|k| (lo[k] + hi[k]) / 2.0),
            raw_half: (0..3)
                .map(|k| (hi[k] - lo[k]) / 2.0 * PAD)
                .fold(MIN_HALF, f64::max),
            raw_z: extent(clouds.points.iter()).map(|(l, h)| (l[2], h[2])),
            canonical_half,
            canon_z: canon.and_then(|c| extent(c.points.iter()).map(|(l, h)| (l[2], h[2]))),
        })
    }
}

/// The blank figure with its column bars (grey raw, blue canonical).
fn canvas(panel: u32, cols: usize, rows: usize) -> Result<Image> {
    let (last, _) = panel_origin(panel, 0, cols - 1);
    let width = last.saturating_add(panel).saturating_add(GAP);
    let (_, height) = panel_origin(panel, rows, 0);
    if u64::from(width) * u64::from(height) > MAX_IMAGE_PIXELS {
        return Err(InspectError::Option {
            key: "panel",
            reason: format!("a {width} x {height} figure is too large"),
        });
    }
    let mut img = Image::new(width, height, FIGURE_BG);
    for col in 0..cols {
        let (x, _) = panel_origin(panel, 0, col);
        let bar = if col < 2 { RAW_BAR } else { CANON_BAR };
        img.fill_rect(
            i64::from(x),
            i64::from(HEADER_H / 3),
            i64::from(panel),
            i64::from(HEADER_H / 3),
            bar,
        );
    }
    Ok(img)
}

/// One row's place and contents: frame `f` of the episode drawn in row `row`.
struct Row<'a> {
    clouds: &'a EpisodeClouds,
    boxes: &'a Boxes,
    color: ColorMode,
    panel: u32,
    row: usize,
    f: usize,
}

impl Row<'_> {
    fn coloring(&self, height: Option<(f64, f64)>) -> Coloring<'_> {
        let stored = match self.color {
            ColorMode::Stored => self.clouds.frame_colors(self.f).map(Coloring::Stored),
            _ => None,
        };
        stored.unwrap_or(height_coloring(height))
    }

    /// Top and side of the raw cloud, with the EE cross and the canonical frame T_t.
    fn draw_raw(&self, img: &mut Image) {
        let (clouds, b, f) = (self.clouds, self.boxes, self.f);
        let ee = clouds.ee.get(f).map(|p| p.map(f64::from));
        let t_frame = clouds.canonical.as_ref().and_then(|c| {
            Some((
                c.translation.get(f)?.map(f64::from),
                c.rotation.get(f)?.map(f64::from),
            ))
        });
        for (col, view) in [View::Top, View::Side].into_iter().enumerate() {
            let proj = Projection {
                view,
                center: b.raw_center,
                half: b.raw_half,
                size: self.panel,
                margin: PANEL_MARGIN,
            };
            let mut p = blank_panel(&proj);
            draw_points(
                &mut p,
                &proj,
                clouds.frame_points(f),
                self.coloring(b.raw_z),
            );
            if let Some((origin, rot)) = t_frame {
                draw_frame(&mut p, &proj, origin, rot, AXIS_FRACTION * b.raw_half);
            }
            if let Some(e) = ee {
                let (x, y) = proj.to_pixel(e);
                p.cross(x, y, 6.0, BLACK);
            }
            let (x, y) = panel_origin(self.panel, self.row, col);
            img.blit(&p, i64::from(x), i64::from(y));
        }
    }

    /// Top and side of the canonical cloud, with its EE cross and the identity frame at 0.
    fn draw_canonical(&self, img: &mut Image) {
        let (Some(c), Some(half)) = (self.clouds.canonical.as_ref(), self.boxes.canonical_half)
        else {
            return;
        };
        let identity = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        for (k, view) in [View::Top, View::Side].into_iter().enumerate() {
            let proj = Projection {
                view,
                center: [0.0; 3],
                half,
                size: self.panel,
                margin: PANEL_MARGIN,
            };
            let mut p = blank_panel(&proj);
            let points = slice_frame(&c.points, self.f, self.clouds.n_points);
            draw_points(&mut p, &proj, points, self.coloring(self.boxes.canon_z));
            draw_frame(&mut p, &proj, [0.0; 3], identity, AXIS_FRACTION * half);
            if let Some(e) = c.ee.get(self.f) {
                let (x, y) = proj.to_pixel(e.map(f64::from));
                p.cross(x, y, 6.0, BLACK);
            }
            let (x, y) = panel_origin(self.panel, self.row, 2 + k);
            img.blit(&p, i64::from(x), i64::from(y));
        }
    }
}

/// Draws the figure of decoded clouds.
pub fn render_figure(clouds: &EpisodeClouds, opts: &FigureOptions) -> Result<Figure> {
    let (frames, color) = check_request(clouds, opts)?;
    let boxes = Boxes::of(clouds)?;
    let canonical = clouds.canonical.is_some();
    let panel = opts.panel;
    let mut img = canvas(panel, if canonical { 4 } else { 2 }, frames.len())?;
    for (row, &f) in frames.iter().enumerate() {
        let (_, y) = panel_origin(panel, row, 0);
        // Frame number, scale 2 (10 px tall), vertically centred on the row.
        let label_y = i64::from(y) + i64::from(panel / 2) - 5;
        img.number(f as u64, 4, label_y, 2, BLACK);
        let r = Row {
            clouds,
            boxes: &boxes,
            color,
            panel,
            row,
            f,
        };
        r.draw_raw(&mut img);
        r.draw_canonical(&mut img);
    }
    Ok(Figure {
        image: img,
        episode: clouds.episode,
        frames,
        canonical,
        color,
        raw_center: boxes.raw_center,
        raw_half: boxes.raw_half,
        canonical_half: boxes.canonical_half,
        panel,
    })
}

fn height_coloring(z: Option<(f64, f64)>) -> Coloring<'static> {
    let (lo, hi) = z.unwrap_or((0.0, 1.0));
    Coloring::Height { lo, hi }
}

/// Writes `image` as a PNG at `path`, atomically (a temporary name beside it, then rename).
pub fn write_png_atomic(image: &Image, path: &Path) -> Result<()> {
    let mut bytes = Vec::new();
    image
        .write_png(&mut bytes)
        .map_err(|source| InspectError::Png {
            path: path.to_path_buf(),
            source,
        })?;
    write_atomic(path, &bytes)?;
    Ok(())
}
