//! What a fit produces per pixel and patch.

use crate::support::{PatchFrame, Support};
use serde::{Deserialize, Serialize};

/// Which model a pixel-patch got.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[repr(u8)]
pub enum Model {
    /// Sees nothing of the patch (no parameters stored).
    Nothing = 0,
    /// `R` times the patch average.
    Diffuse = 1,
    /// `R` times the support average.
    Support = 2,
    /// A diffuse term plus a support.
    DiffuseSupport = 3,
    /// `R` times a quadratic weight over the whole patch
    /// ([`crate::smooth`]): its moments are the readings'.
    Smooth = 4,
}

impl Model {
    /// All models, simplest first.
    pub const ALL: [Model; 5] = [
        Model::Nothing,
        Model::Diffuse,
        Model::Support,
        Model::DiffuseSupport,
        Model::Smooth,
    ];

    /// Decodes the stored byte.
    pub fn from_u8(v: u8) -> Option<Model> {
        Model::ALL.get(v as usize).copied()
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Model::Nothing => "nothing",
            Model::Diffuse => "diffuse",
            Model::Support => "support",
            Model::DiffuseSupport => "diffuse+support",
            Model::Smooth => "smooth",
        }
    }
}

/// The fit of one pixel for one patch. Relighting adds
/// `r * mean(env over support) + rd * mean(env over patch)`, or for
/// [`Model::Smooth`] `r` times the environment under the weight of `shape`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PixelFit {
    /// Camera pixel index (row-major).
    pub pixel: u32,
    /// The model.
    pub model: Model,
    /// Whether the support is determined by the readings (false on the
    /// report set's ridge of equally good rectangles).
    pub identifiable: bool,
    /// Coefficient of the support (for [`Model::Diffuse`], of the whole patch).
    pub r: [f32; 3],
    /// Diffuse coefficient of [`Model::DiffuseSupport`], else zero.
    pub rd: [f32; 3],
    /// The support (the whole patch for [`Model::Diffuse`]).
    pub support: Support,
    /// Horizontal offset per row (pixels) of the support's strips
    /// ([`Support::strips`]); 0 for an axis-aligned rectangle.
    pub shear: f32,
    /// Squared luminance residual over the patterns.
    pub residual: f32,
    /// [`Model::Smooth`]: the weight's normalised moments `[E u, E v, E u^2,
    /// E uv, E v^2]` over the patch ([`crate::smooth`]); zero otherwise.
    pub shape: [f32; 5],
}

impl PixelFit {
    /// A [`Model::Smooth`] entry: `r` times the weight of normalised moments
    /// `shape` over the whole patch `frame` ([`crate::smooth`]).
    pub fn smooth(
        pixel: u32,
        r: [f32; 3],
        shape: [f64; 5],
        frame: PatchFrame,
        residual: f32,
    ) -> PixelFit {
        PixelFit {
            pixel,
            model: Model::Smooth,
            identifiable: true,
            r,
            rd: [0.0; 3],
            support: Support::whole(frame),
            shear: 0.0,
            residual,
            shape: shape.map(|x| x as f32),
        }
    }

    /// Whether the entry's support is sheared (a shear on a model with a
    /// support).
    pub fn is_sheared(&self) -> bool {
        self.shear != 0.0 && matches!(self.model, Model::Support | Model::DiffuseSupport)
    }
}
