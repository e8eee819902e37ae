//! The light a sensor facing part of the screen receives, through the
//! virtual lab's CRT model.
//!
//! The CRT turns the picture's drive levels into radiance per pixel
//! (response, black level, falloff towards the edges); a sensor sees the
//! luminance (Rec. 709 weights) averaged over its region. The result is
//! cached per screen generation, since emitting a whole picture is the
//! costly part and sensors are polled far more often than pictures change.

use devices::{Picture, ScreenSource, ScreenState};
use hemi::PixelRect;
use std::sync::Arc;
use vlab::Crt;

/// Rec. 709 luminance weights.
pub const LUMINANCE: [f64; 3] = [0.2126, 0.7152, 0.0722];

/// Where on the screen a sensor looks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Region {
    /// Fixed monitor pixels (a photodiode on a corner).
    Pixels(PixelRect),
    /// A centred rectangle covering this fraction of the width and height
    /// (a photometer aimed at the middle).
    Centre(f64),
}

impl Region {
    /// The pixels of the region on a `width x height` picture, clipped.
    pub fn rect(&self, width: u32, height: u32) -> PixelRect {
        match *self {
            Region::Pixels(r) => PixelRect {
                x0: r.x0.min(width),
                y0: r.y0.min(height),
                x1: r.x1.min(width),
                y1: r.y1.min(height),
            },
            Region::Centre(f) => {
                let f = f.clamp(0.0, 1.0);
                let (w, h) = (
                    ((width as f64 * f).round() as u32).max(1),
                    ((height as f64 * f).round() as u32).max(1),
                );
                let (x0, y0) = ((width - w.min(width)) / 2, (height - h.min(height)) / 2);
                PixelRect {
                    x0,
                    y0,
                    x1: x0 + w.min(width),
                    y1: y0 + h.min(height),
                }
            }
        }
    }
}

/// Why a sensor cannot see the screen.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LightError {
    /// The sensor's region lies outside the screen.
    #[error("sensor region {rect:?} lies outside the {width}x{height} screen")]
    RegionOutside {
        /// The region, clipped to the screen.
        rect: PixelRect,
        /// Screen width.
        width: u32,
        /// Screen height.
        height: u32,
    },
    /// The CRT model refused the picture.
    #[error("the CRT cannot show the picture: {0}")]
    Crt(#[from] vlab::Error),
}

/// Mean luminance of `crt`'s emission of `picture` over `region`, in the
/// CRT's units (level 255 at the centre = 1).
pub fn region_luminance(crt: &Crt, picture: &Picture, region: Region) -> Result<f64, LightError> {
    let rect = region.rect(picture.width, picture.height);
    if rect.area() == 0 {
        return Err(LightError::RegionOutside {
            rect,
            width: picture.width,
            height: picture.height,
        });
    }
    // The whole picture is emitted, not a crop: the CRT's falloff depends on
    // each pixel's place on the whole screen.
    let radiance = crt.emit(picture)?;
    let mut sum = 0.0;
    for y in rect.y0..rect.y1 {
        for x in rect.x0..rect.x1 {
            let p = radiance[(y * picture.width + x) as usize];
            sum += LUMINANCE[0] * p[0] as f64
                + LUMINANCE[1] * p[1] as f64
                + LUMINANCE[2] * p[2] as f64;
        }
    }
    Ok(sum / rect.area() as f64)
}

/// A screen watched by one sensor, with the last result cached.
pub struct ScreenLight {
    screen: Arc<dyn ScreenSource>,
    crt: Arc<Crt>,
    region: Region,
    cached: Option<(u64, f64)>,
}

impl ScreenLight {
    /// Watches `region` of `screen` through `crt`.
    pub fn new(screen: Arc<dyn ScreenSource>, crt: Arc<Crt>, region: Region) -> ScreenLight {
        ScreenLight {
            screen,
            crt,
            region,
            cached: None,
        }
    }

    /// The screen's generation and the region's luminance now; `None`
    /// while nothing is shown (the sensor sees a dark screen).
    pub fn now(&mut self) -> Result<Option<(u64, f64)>, LightError> {
        let Some(ScreenState {
            picture,
            generation,
            ..
        }) = self.screen.current()
        else {
            return Ok(None);
        };
        if let Some((g, l)) = self.cached {
            if g == generation {
                return Ok(Some((g, l)));
            }
        }
        let l = region_luminance(&self.crt, &picture, self.region)?;
        self.cached = Some((generation, l));
        Ok(Some((generation, l)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use devices::SharedScreen;
    use hemi::Side;
    use vlab::CrtParams;

    #[test]
    fn centre_region_is_centred_and_corner_region_clips() {
        let r = Region::Centre(0.1).rect(1024, 768);
        assert_eq!((r.width(), r.height()), (102, 77));
        assert_eq!(r.x0 + r.x1, 1024);
        let c = Region::Pixels(PixelRect {
            x0: 1000,
            y0: 0,
            x1: 1100,
            y1: 10,
        })
        .rect(1024, 768);
        assert_eq!((c.x1, c.width()), (1024, 24));
    }

    #[test]
    fn luminance_follows_the_crt_and_is_cached_per_generation() {
        let crt = Arc::new(Crt::new(CrtParams::default()).unwrap());
        let screen = SharedScreen::new();
        let mut light =
            ScreenLight::new(Arc::new(screen.clone()), crt.clone(), Region::Centre(0.02));
        assert_eq!(light.now().unwrap(), None);
        let grey = |l: u8| Picture {
            width: 64,
            height: 48,
            data: vec![[l; 3]; 64 * 48],
        };
        screen.publish(Side::Back, grey(255));
        let (g, white) = light.now().unwrap().unwrap();
        // Level 255 at the centre is radiance 1 (a hair of falloff off-centre).
        assert!((white - 1.0).abs() < 0.01, "{white}");
        screen.publish(Side::Back, grey(128));
        let (g2, mid) = light.now().unwrap().unwrap();
        assert_eq!(g2, g + 1);
        let r = crt.level_radiance(128);
        let want =
            LUMINANCE[0] * r[0] as f64 + LUMINANCE[1] * r[1] as f64 + LUMINANCE[2] * r[2] as f64;
        assert!((mid / white - want).abs() < 0.01 * want, "{mid} vs {want}");
        let far = Region::Pixels(PixelRect {
            x0: 70,
            y0: 0,
            x1: 80,
            y1: 5,
        });
        assert!(region_luminance(&crt, &grey(9), far).is_err());
    }
}
