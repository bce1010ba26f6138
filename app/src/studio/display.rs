//! The mosaic as the canvas draws it: per level, a copy of each tile's layers and its
//! GPU textures, made lazily for the tiles in view, at full resolution or at a quarter
//! (level of detail) when zoomed out, and remade when a tile grows or a colour range
//! changes.

use super::jobs::TileUpdate;
use egui::{Color32, ColorImage, TextureHandle, TextureOptions};
use std::collections::BTreeMap;

/// The three layers of a mosaic.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Layer {
    Mosaic,
    Validity,
    Weight,
}

impl Layer {
    pub const ALL: [Layer; 3] = [Layer::Mosaic, Layer::Validity, Layer::Weight];

    pub fn label(&self) -> &'static str {
        match self {
            Layer::Mosaic => "Mosaic",
            Layer::Validity => "Validity",
            Layer::Weight => "Weight",
        }
    }

    fn index(&self) -> usize {
        match self {
            Layer::Mosaic => 0,
            Layer::Validity => 1,
            Layer::Weight => 2,
        }
    }
}

/// How one layer is shown.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LayerStyle {
    pub visible: bool,
    pub opacity: f32,
}

/// Every layer's style and the weight layer's colour range.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerSettings {
    pub styles: [LayerStyle; 3],
    /// Weight mapped to the colour map's ends.
    pub weight_range: (f32, f32),
    /// The back's relief, where the map has one (spec §4.3.1).
    pub relief: LayerStyle,
    /// Height (millimetres, either way) mapped to the diverging map's ends.
    pub relief_range_mm: f32,
}

impl Default for LayerSettings {
    fn default() -> Self {
        Self {
            styles: [
                LayerStyle {
                    visible: true,
                    opacity: 1.0,
                },
                LayerStyle {
                    visible: false,
                    opacity: 0.6,
                },
                LayerStyle {
                    visible: false,
                    opacity: 0.8,
                },
            ],
            weight_range: (0.0, 8.0),
            relief: LayerStyle {
                visible: false,
                opacity: 0.8,
            },
            relief_range_mm: 30.0,
        }
    }
}

impl LayerSettings {
    pub fn style(&self, layer: Layer) -> &LayerStyle {
        &self.styles[layer.index()]
    }

    pub fn style_mut(&mut self, layer: Layer) -> &mut LayerStyle {
        &mut self.styles[layer.index()]
    }
}

/// Texture per layer, at full resolution and at a quarter.
#[derive(Default)]
struct Textures {
    full: [Option<TextureHandle>; 3],
    quarter: [Option<TextureHandle>; 3],
    /// The weight range the weight textures were made for.
    weight_range: (f32, f32),
}

pub struct DisplayTile {
    pub m: Vec<u8>,
    pub v: Vec<u8>,
    pub w: Vec<u16>,
    textures: Textures,
}

/// One level's tiles.
pub struct DisplayLevel {
    pub level: Option<String>,
    pub resolution_m: f64,
    pub tile_px: u32,
    pub tiles: BTreeMap<(i64, i64), DisplayTile>,
    /// The back's relief the mosaic was projected onto, where the build estimated it.
    pub relief: Option<std::sync::Arc<timtam_core::relief::Relief>>,
    /// Its texture, and the range (millimetres) it was made for.
    relief_texture: Option<(f32, TextureHandle)>,
}

impl DisplayLevel {
    pub fn name(&self) -> String {
        self.level
            .clone()
            .unwrap_or_else(|| "(single level)".into())
    }

    /// World bounds `[x_min, y_min, x_max, y_max]` of the tiles that hold data.
    pub fn world_bounds(&self) -> Option<[f64; 4]> {
        let tp = self.tile_px as f64 * self.resolution_m;
        let mut out: Option<[f64; 4]> = None;
        for (tx, ty) in self.tiles.keys() {
            let (x0, y1) = (*tx as f64 * tp, -(*ty as f64) * tp);
            let b = [x0, y1 - tp, x0 + tp, y1];
            out = Some(match out {
                None => b,
                Some(o) => [
                    o[0].min(b[0]),
                    o[1].min(b[1]),
                    o[2].max(b[2]),
                    o[3].max(b[3]),
                ],
            });
        }
        out
    }

    /// World rectangle `[x0, y_top, x1, y_bottom]` of a tile.
    pub fn tile_world_rect(&self, key: (i64, i64)) -> [f64; 4] {
        let tp = self.tile_px as f64 * self.resolution_m;
        let (x0, y_top) = (key.0 as f64 * tp, -(key.1 as f64) * tp);
        [x0, y_top, x0 + tp, y_top - tp]
    }

    /// The layer values under a world point: `(M, V, W)`.
    pub fn sample(&self, x: f64, y: f64) -> Option<(u8, bool, u16)> {
        let tp = self.tile_px as i64;
        let c = (x / self.resolution_m).floor() as i64;
        let q = (-y / self.resolution_m).floor() as i64;
        let key = (c.div_euclid(tp), q.div_euclid(tp));
        let tile = self.tiles.get(&key)?;
        let i = (q.rem_euclid(tp) * tp + c.rem_euclid(tp)) as usize;
        Some((*tile.m.get(i)?, *tile.v.get(i)? != 0, *tile.w.get(i)?))
    }

    /// The relief's height under a world point, millimetres, where it was estimated.
    pub fn relief_mm(&self, x: f64, y: f64) -> Option<f64> {
        let relief = self.relief.as_deref()?;
        let (i, j) = relief.cell_at([x, y])?;
        let z = *relief.heights_m.get(j * relief.width + i)?;
        z.is_finite().then(|| relief.height_at([x, y]) * 1e3)
    }

    /// The relief's texture for heights of ±`range_mm` (made now if missing or made for
    /// another range) and the world rectangle `[x0, y_top, x1, y_bottom]` it covers.
    pub fn relief_texture(
        &mut self,
        ctx: &egui::Context,
        range_mm: f32,
    ) -> Option<(TextureHandle, [f64; 4])> {
        let relief = self.relief.clone()?;
        let stale = self
            .relief_texture
            .as_ref()
            .is_none_or(|(made_for, _)| *made_for != range_mm);
        if stale {
            let span = (range_mm.max(0.1) / 1e3) as f64;
            let pixels = relief
                .heights_m
                .iter()
                .map(|&z| {
                    if z.is_finite() {
                        let [r, g, b] = timtam_core::colormap::diverging(z as f64 / span);
                        Color32::from_rgb(r, g, b)
                    } else {
                        Color32::TRANSPARENT
                    }
                })
                .collect();
            let image = ColorImage::new([relief.width, relief.height], pixels);
            let texture = ctx.load_texture("relief", image, TextureOptions::LINEAR);
            self.relief_texture = Some((range_mm, texture));
        }
        let (x0, y_top) = relief.origin();
        let rect = [
            x0,
            y_top,
            x0 + relief.width as f64 * relief.cell_m,
            y_top - relief.height as f64 * relief.cell_m,
        ];
        self.relief_texture.as_ref().map(|(_, t)| (t.clone(), rect))
    }

    /// The texture of a tile's layer, made now if missing or stale.
    pub fn texture(
        &mut self,
        ctx: &egui::Context,
        key: (i64, i64),
        layer: Layer,
        quarter: bool,
        weight_range: (f32, f32),
    ) -> Option<TextureHandle> {
        let tp = self.tile_px as usize;
        let tile = self.tiles.get_mut(&key)?;
        if layer == Layer::Weight && tile.textures.weight_range != weight_range {
            tile.textures.full[2] = None;
            tile.textures.quarter[2] = None;
            tile.textures.weight_range = weight_range;
        }
        let slot = if quarter {
            &mut tile.textures.quarter[layer.index()]
        } else {
            &mut tile.textures.full[layer.index()]
        };
        if slot.is_none() {
            let step = if quarter { 4 } else { 1 };
            let image = tile_image(&tile.m, &tile.v, &tile.w, tp, step, layer, weight_range);
            let name = format!("tile {key:?} {layer:?} {step}");
            *slot = Some(ctx.load_texture(name, image, TextureOptions::NEAREST));
        }
        slot.clone()
    }
}

/// A layer of a tile as an image, every `step`-th pixel.
fn tile_image(
    m: &[u8],
    v: &[u8],
    w: &[u16],
    tp: usize,
    step: usize,
    layer: Layer,
    weight_range: (f32, f32),
) -> ColorImage {
    let n = tp / step;
    let mut pixels = Vec::with_capacity(n * n);
    let (lo, hi) = weight_range;
    let span = (hi - lo).max(1e-6);
    for row in 0..n {
        for col in 0..n {
            let i = row * step * tp + col * step;
            let valid = v.get(i).copied().unwrap_or(0) != 0;
            let c = match layer {
                Layer::Mosaic if valid => {
                    let g = m.get(i).copied().unwrap_or(0);
                    Color32::from_gray(g)
                }
                Layer::Validity => {
                    if valid {
                        super::style::VALID
                    } else if w.get(i).copied().unwrap_or(0) > 0
                        || m.get(i).copied().unwrap_or(0) > 0
                    {
                        super::style::INVALID
                    } else {
                        Color32::TRANSPARENT
                    }
                }
                Layer::Weight if valid => {
                    let t = ((w.get(i).copied().unwrap_or(0) as f32 - lo) / span).clamp(0.0, 1.0);
                    let [r, g, b] = timtam_core::colormap::viridis(t as f64);
                    Color32::from_rgb(r, g, b)
                }
                _ => Color32::TRANSPARENT,
            };
            pixels.push(c);
        }
    }
    ColorImage::new([n, n], pixels)
}

/// Every level's tiles; what the canvas shows.
#[derive(Default)]
pub struct DisplayMap {
    pub levels: Vec<DisplayLevel>,
    /// Frames in the mosaic shown.
    pub frames_done: usize,
    /// Frames the finished mosaic has.
    pub frames_total: usize,
}

impl DisplayMap {
    pub fn new(levels: &[Option<String>], tile_px: u32, resolution_m: f64, total: usize) -> Self {
        Self {
            levels: levels
                .iter()
                .map(|l| DisplayLevel {
                    level: l.clone(),
                    resolution_m,
                    tile_px,
                    tiles: BTreeMap::new(),
                    relief: None,
                    relief_texture: None,
                })
                .collect(),
            frames_done: 0,
            frames_total: total,
        }
    }

    pub fn apply(&mut self, updates: Vec<TileUpdate>, frames_done: usize) {
        for u in updates {
            if let Some(level) = self.levels.get_mut(u.level) {
                level.tiles.insert(
                    u.key,
                    DisplayTile {
                        m: u.m,
                        v: u.v,
                        w: u.w,
                        textures: Textures::default(),
                    },
                );
            }
        }
        self.frames_done = frames_done;
    }

    /// The largest weight anywhere, for the default colour range.
    pub fn max_weight(&self) -> u16 {
        self.levels
            .iter()
            .flat_map(|l| l.tiles.values())
            .flat_map(|t| {
                t.w.iter()
                    .zip(&t.v)
                    .filter(|(_, v)| **v != 0)
                    .map(|(w, _)| *w)
            })
            .max()
            .unwrap_or(0)
    }
}
