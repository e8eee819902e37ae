//! Hemicube geometry: one definition for the rig, the fit and the virtual lab.
//!
//! World frame: the object stands at the origin, `+y` is up, the camera
//! stands on the open `+z` side looking towards `-z`. Each of the four other
//! sides can hold the monitor:
//!
//! | side  | plane (default) | pixel `+x` runs | pixel `+y` runs |
//! |-------|-----------------|-----------------|-----------------|
//! | top   | `y = +d`        | `+x`            | `+z` (towards camera) |
//! | left  | `x = -d`        | `-z` (towards back) | `-y` (down) |
//! | back  | `z = -d`        | `+x`            | `-y` (down)     |
//! | right | `x = +d`        | `+z` (towards camera) | `-y` (down) |
//!
//! so that, seen from the object, every monitor's pixel `(0, 0)` is its
//! top-left corner as the operator sees the screen. Patch coordinates
//! `(u, v)` in `[0, 1]^2` run with pixel `x` and pixel `y` inside a patch.

use crate::error::{Error, Result};
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One side of the hemicube on which the monitor can stand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// Above the object.
    Top,
    /// The object's left as the camera sees it (`-x`).
    Left,
    /// Behind the object, facing the camera (`-z`).
    Back,
    /// The object's right as the camera sees it (`+x`).
    Right,
}

impl Side {
    /// The four sides in capture order.
    pub const ALL: [Side; 4] = [Side::Top, Side::Left, Side::Back, Side::Right];

    /// Lower-case name used in files and configuration.
    pub fn name(self) -> &'static str {
        match self {
            Side::Top => "top",
            Side::Left => "left",
            Side::Back => "back",
            Side::Right => "right",
        }
    }

    /// Unit vector from the object towards this side's monitor.
    pub fn outward(self) -> DVec3 {
        match self {
            Side::Top => DVec3::Y,
            Side::Left => -DVec3::X,
            Side::Back => -DVec3::Z,
            Side::Right => DVec3::X,
        }
    }
}

impl std::fmt::Display for Side {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Side {
    type Err = Error;
    fn from_str(s: &str) -> Result<Side> {
        Side::ALL
            .into_iter()
            .find(|side| side.name() == s)
            .ok_or_else(|| Error::UnknownName {
                what: "side",
                name: s.to_string(),
                expected: "top, left, back, right".into(),
            })
    }
}

/// Where a monitor's visible screen is and which way its pixels run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MonitorPose {
    /// Centre of the visible screen, metres.
    pub center: [f64; 3],
    /// Unit direction of increasing pixel `x`.
    pub x_axis: [f64; 3],
    /// Unit direction of increasing pixel `y` (down the screen).
    pub y_axis: [f64; 3],
    /// Visible width in metres.
    pub width_m: f64,
    /// Visible height in metres.
    pub height_m: f64,
    /// Horizontal resolution in pixels.
    pub px_w: u32,
    /// Vertical resolution in pixels.
    pub px_h: u32,
}

impl MonitorPose {
    /// The default for `side`: a 19-inch 4:3 CRT (36.6 x 27.4 cm visible) at
    /// 1024x768, its screen 40 cm from the object.
    pub fn default_for(side: Side) -> MonitorPose {
        let d = 0.40;
        let (x_axis, y_axis) = match side {
            Side::Top => (DVec3::X, DVec3::Z),
            Side::Left => (-DVec3::Z, -DVec3::Y),
            Side::Back => (DVec3::X, -DVec3::Y),
            Side::Right => (DVec3::Z, -DVec3::Y),
        };
        MonitorPose {
            center: (side.outward() * d).to_array(),
            x_axis: x_axis.to_array(),
            y_axis: y_axis.to_array(),
            width_m: 0.366,
            height_m: 0.274,
            px_w: 1024,
            px_h: 768,
        }
    }

    /// Centre as a vector.
    pub fn center(&self) -> DVec3 {
        DVec3::from_array(self.center)
    }
    /// Pixel-`x` direction as a vector.
    pub fn x_axis(&self) -> DVec3 {
        DVec3::from_array(self.x_axis)
    }
    /// Pixel-`y` direction as a vector.
    pub fn y_axis(&self) -> DVec3 {
        DVec3::from_array(self.y_axis)
    }

    /// Unit normal of the screen pointing towards the object's side.
    pub fn normal(&self) -> DVec3 {
        let n = self.x_axis().cross(self.y_axis()).normalize();
        if n.dot(self.center()) > 0.0 {
            -n
        } else {
            n
        }
    }

    /// Number of pixels.
    pub fn n_pixels(&self) -> usize {
        self.px_w as usize * self.px_h as usize
    }

    /// Area of one pixel in square metres.
    pub fn pixel_area(&self) -> f64 {
        self.width_m * self.height_m / self.n_pixels() as f64
    }

    /// World position of a point given in continuous pixel coordinates
    /// (`(0, 0)` is the top-left corner of pixel 0, `(px_w, px_h)` the
    /// bottom-right corner of the last pixel).
    pub fn point_at(&self, px: f64, py: f64) -> DVec3 {
        let fx = px / self.px_w as f64 - 0.5;
        let fy = py / self.px_h as f64 - 0.5;
        self.center() + self.x_axis() * (fx * self.width_m) + self.y_axis() * (fy * self.height_m)
    }

    /// World position of the centre of pixel `(x, y)`.
    pub fn pixel_center(&self, x: u32, y: u32) -> DVec3 {
        self.point_at(x as f64 + 0.5, y as f64 + 0.5)
    }

    /// Where the ray `origin + t dir` (t > 0) meets the screen plane, as
    /// `(t, px, py)` in continuous pixel coordinates, if it hits the visible
    /// screen from its front.
    pub fn intersect(&self, origin: DVec3, dir: DVec3) -> Option<(f64, f64, f64)> {
        let n = self.normal();
        let denom = dir.dot(n);
        if denom >= -1e-12 {
            return None; // parallel, or hitting the back of the screen
        }
        let t = (self.center() - origin).dot(n) / denom;
        if t <= 0.0 || !t.is_finite() {
            return None;
        }
        let rel = origin + dir * t - self.center();
        let px = (rel.dot(self.x_axis()) / self.width_m + 0.5) * self.px_w as f64;
        let py = (rel.dot(self.y_axis()) / self.height_m + 0.5) * self.px_h as f64;
        let inside = (0.0..self.px_w as f64).contains(&px) && (0.0..self.px_h as f64).contains(&py);
        inside.then_some((t, px, py))
    }

    fn validate(&self, field: &str) -> Result<()> {
        let finite = |v: &[f64; 3]| v.iter().all(|c| c.is_finite());
        if !finite(&self.center) || !finite(&self.x_axis) || !finite(&self.y_axis) {
            return Err(Error::invalid(field, "coordinates must be finite"));
        }
        let (x, y) = (self.x_axis(), self.y_axis());
        if (x.length() - 1.0).abs() > 1e-6 {
            return Err(Error::invalid(
                format!("{field}.x_axis"),
                "must be a unit vector",
            ));
        }
        if (y.length() - 1.0).abs() > 1e-6 {
            return Err(Error::invalid(
                format!("{field}.y_axis"),
                "must be a unit vector",
            ));
        }
        if x.dot(y).abs() > 1e-6 {
            return Err(Error::invalid(
                format!("{field}.y_axis"),
                "must be perpendicular to x_axis",
            ));
        }
        for (name, v) in [("width_m", self.width_m), ("height_m", self.height_m)] {
            if !(v.is_finite() && v > 0.0 && v < 10.0) {
                return Err(Error::invalid(
                    format!("{field}.{name}"),
                    format!("{v} is not a size between 0 and 10 m"),
                ));
            }
        }
        for (name, v) in [("px_w", self.px_w), ("px_h", self.px_h)] {
            if !(1..=16384).contains(&v) {
                return Err(Error::invalid(
                    format!("{field}.{name}"),
                    format!("{v} is not between 1 and 16384 pixels"),
                ));
            }
        }
        let dist = self.center().dot(self.normal()).abs();
        if dist < 0.01 {
            return Err(Error::invalid(
                format!("{field}.center"),
                "the screen plane passes through the object",
            ));
        }
        Ok(())
    }
}

/// A rectangle of whole monitor pixels, `x0 <= x < x1`, `y0 <= y < y1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct PixelRect {
    /// First column.
    pub x0: u32,
    /// First row.
    pub y0: u32,
    /// One past the last column.
    pub x1: u32,
    /// One past the last row.
    pub y1: u32,
}

impl PixelRect {
    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.x1 - self.x0
    }
    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.y1 - self.y0
    }
    /// Number of pixels.
    pub fn area(&self) -> u64 {
        self.width() as u64 * self.height() as u64
    }
    /// Whether pixel `(x, y)` lies inside.
    pub fn contains(&self, x: u32, y: u32) -> bool {
        (self.x0..self.x1).contains(&x) && (self.y0..self.y1).contains(&y)
    }
    /// Patch coordinates `(u, v)` of the centre of pixel `(x, y)`:
    /// `u = (x - x0 + 0.5) / width`, `v = (y - y0 + 0.5) / height`.
    pub fn uv_of_pixel(&self, x: u32, y: u32) -> (f64, f64) {
        (
            (x as f64 - self.x0 as f64 + 0.5) / self.width() as f64,
            (y as f64 - self.y0 as f64 + 0.5) / self.height() as f64,
        )
    }
}

/// The division of a monitor into `nu x nv` patches.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatchGrid {
    /// Patches across (along pixel `x`, patch `u`).
    pub nu: u32,
    /// Patches down (along pixel `y`, patch `v`).
    pub nv: u32,
}

impl Default for PatchGrid {
    fn default() -> Self {
        PatchGrid { nu: 4, nv: 4 }
    }
}

impl PatchGrid {
    /// Number of patches.
    pub fn n_patches(&self) -> usize {
        (self.nu * self.nv) as usize
    }

    /// Column and row of patch `patch_idx` (row-major: `idx = row * nu + col`).
    pub fn col_row(&self, patch_idx: usize) -> (u32, u32) {
        (patch_idx as u32 % self.nu, patch_idx as u32 / self.nu)
    }

    /// The monitor pixels of patch `patch_idx` on a `px_w x px_h` monitor:
    /// column `c` covers `x` from `floor(c * px_w / nu)` to
    /// `floor((c + 1) * px_w / nu)`, rows likewise.
    pub fn patch_rect(&self, patch_idx: usize, px_w: u32, px_h: u32) -> PixelRect {
        let (c, r) = self.col_row(patch_idx);
        let edge = |i: u32, n: u32, len: u32| ((i as u64 * len as u64) / n as u64) as u32;
        PixelRect {
            x0: edge(c, self.nu, px_w),
            x1: edge(c + 1, self.nu, px_w),
            y0: edge(r, self.nv, px_h),
            y1: edge(r + 1, self.nv, px_h),
        }
    }

    /// The patch holding monitor pixel `(x, y)`.
    pub fn patch_of_pixel(&self, x: u32, y: u32, px_w: u32, px_h: u32) -> usize {
        // floor(x nu / w) is never past the right patch, at most one before it.
        let locate = |p: u32, n: u32, len: u32| {
            let edge = |i: u32| ((i as u64 * len as u64) / n as u64) as u32;
            let mut i = ((p as u64 * n as u64) / len as u64).min(n as u64 - 1) as u32;
            while i + 1 < n && edge(i + 1) <= p {
                i += 1;
            }
            i
        };
        (locate(y, self.nv, px_h) * self.nu + locate(x, self.nu, px_w)) as usize
    }
}

/// The camera on the open side.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraPose {
    /// Position of the centre of projection, metres.
    pub position: [f64; 3],
    /// Point the camera looks at.
    pub look_at: [f64; 3],
    /// Approximate up direction.
    pub up: [f64; 3],
    /// Vertical field of view in degrees.
    pub vfov_deg: f64,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl Default for CameraPose {
    fn default() -> Self {
        CameraPose {
            position: [0.0, 0.22, 0.95],
            look_at: [0.0, -0.03, 0.0],
            up: [0.0, 1.0, 0.0],
            vfov_deg: 24.0,
            width: 320,
            height: 240,
        }
    }
}

impl CameraPose {
    /// The primary ray through continuous image coordinates `(px, py)`
    /// (`(0, 0)` the top-left corner of the image): origin and unit direction.
    pub fn ray(&self, px: f64, py: f64) -> (DVec3, DVec3) {
        let eye = DVec3::from_array(self.position);
        let fwd = (DVec3::from_array(self.look_at) - eye).normalize();
        let right = fwd.cross(DVec3::from_array(self.up)).normalize();
        let up = right.cross(fwd);
        let half_h = (self.vfov_deg.to_radians() / 2.0).tan();
        let half_w = half_h * self.width as f64 / self.height as f64;
        let sx = (px / self.width as f64 * 2.0 - 1.0) * half_w;
        let sy = (1.0 - py / self.height as f64 * 2.0) * half_h;
        (eye, (fwd + right * sx + up * sy).normalize())
    }

    fn validate(&self, field: &str) -> Result<()> {
        if !(self.vfov_deg > 1.0 && self.vfov_deg < 170.0) {
            return Err(Error::invalid(
                format!("{field}.vfov_deg"),
                format!("{} is not between 1 and 170 degrees", self.vfov_deg),
            ));
        }
        for (name, v) in [("width", self.width), ("height", self.height)] {
            if !(1..=20000).contains(&v) {
                return Err(Error::invalid(
                    format!("{field}.{name}"),
                    format!("{v} is not between 1 and 20000 pixels"),
                ));
            }
        }
        let eye = DVec3::from_array(self.position);
        let fwd = DVec3::from_array(self.look_at) - eye;
        if !fwd.is_finite() || fwd.length() < 1e-6 {
            return Err(Error::invalid(
                format!("{field}.look_at"),
                "must differ from position",
            ));
        }
        if fwd.normalize().cross(DVec3::from_array(self.up)).length() < 1e-6 {
            return Err(Error::invalid(
                format!("{field}.up"),
                "must not be parallel to the viewing direction",
            ));
        }
        Ok(())
    }
}

/// One side in use: where its monitor stands and how it is divided.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SideSetup {
    /// Which side.
    pub side: Side,
    /// The monitor's pose there.
    pub monitor: MonitorPose,
    /// The patch grid on that monitor.
    #[serde(default)]
    pub grid: PatchGrid,
}

impl SideSetup {
    /// The default monitor and a 4x4 grid on `side`.
    pub fn default_for(side: Side) -> SideSetup {
        SideSetup {
            side,
            monitor: MonitorPose::default_for(side),
            grid: PatchGrid::default(),
        }
    }

    /// Pixels of patch `patch_idx` on this side's monitor.
    pub fn patch_rect(&self, patch_idx: usize) -> PixelRect {
        self.grid
            .patch_rect(patch_idx, self.monitor.px_w, self.monitor.px_h)
    }
}

/// The whole rig's geometry: camera plus the sides in use, in capture order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hemicube {
    /// The camera.
    pub camera: CameraPose,
    /// The sides in use, each at most once, in capture order.
    pub sides: Vec<SideSetup>,
}

impl Default for Hemicube {
    fn default() -> Self {
        Hemicube {
            camera: CameraPose::default(),
            sides: Side::ALL
                .iter()
                .map(|&s| SideSetup::default_for(s))
                .collect(),
        }
    }
}

impl Hemicube {
    /// The set-up of `side`, if in use.
    pub fn side(&self, side: Side) -> Option<&SideSetup> {
        self.sides.iter().find(|s| s.side == side)
    }

    /// The same geometry with every side's grid replaced by `grid`.
    pub fn with_grid(mut self, grid: PatchGrid) -> Hemicube {
        for s in &mut self.sides {
            s.grid = grid;
        }
        self
    }

    /// The same geometry with every monitor at `px_w x px_h` pixels.
    pub fn with_monitor_resolution(mut self, px_w: u32, px_h: u32) -> Hemicube {
        for s in &mut self.sides {
            s.monitor.px_w = px_w;
            s.monitor.px_h = px_h;
        }
        self
    }

    /// Checks every value; the error names the field.
    pub fn validate(&self) -> Result<()> {
        self.camera.validate("camera")?;
        // Readers allocate camera images and monitor pictures from these
        // sizes before any image confirms them.
        let max = crate::limits::Limits::from_env().max_pixels;
        let cam = self.camera.width as u64 * self.camera.height as u64;
        if cam > max {
            return Err(Error::invalid(
                "camera",
                format!(
                    "{} x {} pixels is over the limit of {max} pixels",
                    self.camera.width, self.camera.height
                ),
            ));
        }
        if self.sides.is_empty() {
            return Err(Error::invalid("sides", "at least one side is needed"));
        }
        for (i, s) in self.sides.iter().enumerate() {
            let field = format!("sides[{i}] ({})", s.side);
            if self.sides[..i].iter().any(|o| o.side == s.side) {
                return Err(Error::invalid(format!("{field}.side"), "side listed twice"));
            }
            s.monitor.validate(&format!("{field}.monitor"))?;
            if s.monitor.px_w as u64 * s.monitor.px_h as u64 > max {
                return Err(Error::invalid(
                    format!("{field}.monitor"),
                    format!(
                        "{} x {} pixels is over the limit of {max} pixels",
                        s.monitor.px_w, s.monitor.px_h
                    ),
                ));
            }
            let g = s.grid;
            if !(1..=64).contains(&g.nu) || !(1..=64).contains(&g.nv) {
                return Err(Error::invalid(
                    format!("{field}.grid"),
                    format!("{}x{} is not between 1x1 and 64x64", g.nu, g.nv),
                ));
            }
            if s.monitor.px_w / g.nu < 2 || s.monitor.px_h / g.nv < 2 {
                return Err(Error::invalid(
                    format!("{field}.grid"),
                    "patches must be at least 2x2 monitor pixels",
                ));
            }
        }
        Ok(())
    }

    /// Parses and validates a TOML document; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<Hemicube> {
        let cube: Hemicube = toml::from_str(text).map_err(|e| Error::Toml {
            path: origin.to_path_buf(),
            message: e.to_string(),
        })?;
        cube.validate()?;
        Ok(cube)
    }

    /// Reads and validates a TOML file.
    pub fn load(path: &Path) -> Result<Hemicube> {
        let text = crate::limits::Limits::from_env().read_text(path)?;
        Hemicube::from_toml_str(&text, path)
    }

    /// The geometry as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("geometry serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_monitors_face_the_object() {
        let cube = Hemicube::default();
        cube.validate().unwrap();
        for s in &cube.sides {
            let m = &s.monitor;
            assert!(
                (m.normal() + s.side.outward()).length() < 1e-12,
                "{}",
                s.side
            );
            // A ray from the object along the outward axis hits the screen centre.
            let (t, px, py) = m.intersect(DVec3::ZERO, s.side.outward()).unwrap();
            assert!((t - 0.4).abs() < 1e-12);
            assert!((px - 512.0).abs() < 1e-9 && (py - 384.0).abs() < 1e-9);
        }
        // Seen from the object, the back monitor's pixel (0,0) is top-left: -x, +y.
        let back = cube.side(Side::Back).unwrap();
        let p = back.monitor.pixel_center(0, 0);
        assert!(p.x < 0.0 && p.y > 0.0);
        // The left monitor's left edge (seen from the object) is towards the camera.
        let left = cube.side(Side::Left).unwrap();
        assert!(left.monitor.pixel_center(0, 0).z > 0.0);
    }

    #[test]
    fn intersect_roundtrips_point_at() {
        let m = MonitorPose::default_for(Side::Right);
        let target = m.point_at(100.25, 700.5);
        let (_, px, py) = m
            .intersect(
                DVec3::new(0.01, 0.02, -0.03),
                (target - DVec3::new(0.01, 0.02, -0.03)).normalize(),
            )
            .unwrap();
        assert!((px - 100.25).abs() < 1e-9 && (py - 700.5).abs() < 1e-9);
        assert!(m.intersect(DVec3::ZERO, -DVec3::X).is_none());
    }

    #[test]
    fn patches_tile_the_monitor() {
        let grid = PatchGrid { nu: 3, nv: 5 };
        let (w, h) = (1000, 768);
        let mut count = vec![0u32; (w * h) as usize];
        for p in 0..grid.n_patches() {
            let r = grid.patch_rect(p, w, h);
            for y in r.y0..r.y1 {
                for x in r.x0..r.x1 {
                    count[(y * w + x) as usize] += 1;
                    assert_eq!(grid.patch_of_pixel(x, y, w, h), p);
                }
            }
        }
        assert!(count.iter().all(|&c| c == 1));
        let r = grid.patch_rect(0, w, h);
        assert_eq!(
            r.uv_of_pixel(r.x0, r.y0),
            (0.5 / r.width() as f64, 0.5 / r.height() as f64)
        );
    }

    #[test]
    fn toml_roundtrip_and_errors_name_fields() {
        let cube = Hemicube::default();
        let back = Hemicube::from_toml_str(&cube.to_toml(), Path::new("x.toml")).unwrap();
        assert_eq!(back, cube);
        let mut bad = cube.clone();
        bad.sides[2].grid.nu = 0;
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("sides[2] (back).grid"), "{e}");
        let mut bad = cube.clone();
        bad.sides[1].monitor.x_axis = [1.0, 1.0, 0.0];
        assert!(bad.validate().unwrap_err().to_string().contains("x_axis"));
        let mut bad = cube.clone();
        bad.sides.push(bad.sides[0].clone());
        assert!(bad.validate().unwrap_err().to_string().contains("twice"));
        let e = Hemicube::from_toml_str("[camera]\nwidth = 3", Path::new("cfg/rig.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("cfg/rig.toml:"), "{e}");
    }

    #[test]
    fn camera_ray_points_forward() {
        let cam = CameraPose::default();
        let (o, d) = cam.ray(cam.width as f64 / 2.0, cam.height as f64 / 2.0);
        let want = (DVec3::from_array(cam.look_at) - o).normalize();
        assert!((d - want).length() < 1e-12);
        let (_, top_left) = cam.ray(0.0, 0.0);
        assert!(top_left.x < 0.0 && top_left.y > d.y);
    }
}
