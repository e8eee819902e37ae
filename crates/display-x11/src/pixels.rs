//! Conversion between [`Picture`]s and the bytes of X images in the server's pixel format.
//!
//! The window needs a 24-bit TrueColor visual with 8 bits per channel, so a
//! drive level goes to the server unchanged: no palette, no dithering.

use devices::Picture;
use x11rb::protocol::xproto::{ImageOrder, Screen, Setup, VisualClass, Visualid};

/// Why the server's pixel format cannot carry drive levels unchanged, or an
/// image read back does not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PixelFormatError {
    /// No 24-bit TrueColor visual on the screen.
    #[error("the X screen has no 24-bit TrueColor visual (start the server with depth 24)")]
    NoTrueColorVisual,
    /// A channel of the visual is not 8 bits wide.
    #[error("visual {visual:#x} has channel mask {mask:#x}, not 8 bits per channel")]
    ChannelMask {
        /// The visual.
        visual: Visualid,
        /// The channel's mask.
        mask: u32,
    },
    /// The server lists no image format for depth 24.
    #[error("the X server lists no image format for depth 24")]
    NoDepth24Format,
    /// Depth-24 images use an unsupported pixel size.
    #[error("depth-24 images use {0} bits per pixel; only 24 and 32 are supported")]
    BitsPerPixel(u8),
    /// An image read back is shorter than its size needs.
    #[error("image of {width}x{height} came back with {got} bytes, expected {expected}")]
    ShortImage {
        /// Width asked for.
        width: u32,
        /// Height asked for.
        height: u32,
        /// Bytes received.
        got: usize,
        /// Bytes needed.
        expected: usize,
    },
}

impl From<PixelFormatError> for devices::DisplayError {
    fn from(e: PixelFormatError) -> Self {
        devices::DisplayError::Backend(e.to_string())
    }
}

/// How the server lays out one pixel of a depth-24 TrueColor image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PixelFormat {
    /// The visual used for the window.
    pub visual: Visualid,
    /// Depth in bits (24).
    pub depth: u8,
    /// Bits each pixel takes in an image (24 or 32).
    pub bits_per_pixel: u8,
    /// Rows are padded to a multiple of this many bits.
    pub scanline_pad: u8,
    /// Whether multi-byte pixels are stored most significant byte first.
    pub msb_first: bool,
    /// Bit shifts of red, green and blue inside a pixel value.
    pub shifts: [u32; 3],
}

impl PixelFormat {
    /// Finds a 24-bit TrueColor visual on `screen` (the root visual if it is one)
    /// and the image format that goes with it.
    pub fn for_screen(setup: &Setup, screen: &Screen) -> Result<PixelFormat, PixelFormatError> {
        let mut candidates = Vec::new();
        for depth in screen.allowed_depths.iter().filter(|d| d.depth == 24) {
            for vt in &depth.visuals {
                if vt.class == VisualClass::TRUE_COLOR {
                    candidates.push(*vt);
                }
            }
        }
        let vt = candidates
            .iter()
            .find(|v| v.visual_id == screen.root_visual)
            .or_else(|| candidates.first())
            .copied()
            .ok_or(PixelFormatError::NoTrueColorVisual)?;
        let mut shifts = [0u32; 3];
        for (i, mask) in [vt.red_mask, vt.green_mask, vt.blue_mask]
            .iter()
            .enumerate()
        {
            let shift = mask.trailing_zeros();
            if mask >> shift != 0xff {
                return Err(PixelFormatError::ChannelMask {
                    visual: vt.visual_id,
                    mask: *mask,
                });
            }
            shifts[i] = shift;
        }
        let format = setup
            .pixmap_formats
            .iter()
            .find(|f| f.depth == 24)
            .ok_or(PixelFormatError::NoDepth24Format)?;
        if format.bits_per_pixel != 24 && format.bits_per_pixel != 32 {
            return Err(PixelFormatError::BitsPerPixel(format.bits_per_pixel));
        }
        Ok(PixelFormat {
            visual: vt.visual_id,
            depth: 24,
            bits_per_pixel: format.bits_per_pixel,
            scanline_pad: format.scanline_pad,
            msb_first: setup.image_byte_order == ImageOrder::MSB_FIRST,
            shifts,
        })
    }

    /// Bytes per pixel in an image.
    pub fn bytes_per_pixel(&self) -> usize {
        self.bits_per_pixel as usize / 8
    }

    /// Bytes per image row of `width` pixels, padding included.
    pub fn stride(&self, width: u32) -> usize {
        let bits = width as usize * self.bits_per_pixel as usize;
        let pad = self.scanline_pad.max(8) as usize;
        bits.div_ceil(pad) * pad / 8
    }

    fn pixel_value(&self, rgb: [u8; 3]) -> u32 {
        (rgb[0] as u32) << self.shifts[0]
            | (rgb[1] as u32) << self.shifts[1]
            | (rgb[2] as u32) << self.shifts[2]
    }

    fn channels(&self, value: u32) -> [u8; 3] {
        [
            (value >> self.shifts[0]) as u8,
            (value >> self.shifts[1]) as u8,
            (value >> self.shifts[2]) as u8,
        ]
    }

    /// Encodes rows `y0..y1` of `picture`, each level mapped through `map`.
    pub fn encode_rows(
        &self,
        picture: &Picture,
        y0: u32,
        y1: u32,
        map: impl Fn([u8; 3]) -> [u8; 3],
    ) -> Vec<u8> {
        let stride = self.stride(picture.width);
        let bpp = self.bytes_per_pixel();
        let mut out = vec![0u8; stride * (y1 - y0) as usize];
        for (row_idx, y) in (y0..y1).enumerate() {
            let row =
                &picture.data[(y * picture.width) as usize..((y + 1) * picture.width) as usize];
            let dst = &mut out[row_idx * stride..row_idx * stride + row.len() * bpp];
            for (px, chunk) in row.iter().zip(dst.chunks_exact_mut(bpp)) {
                let v = self.pixel_value(map(*px));
                let bytes = if self.msb_first {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                };
                match (bpp, self.msb_first) {
                    (4, _) => chunk.copy_from_slice(&bytes),
                    (3, false) => chunk.copy_from_slice(&bytes[..3]),
                    (_, _) => chunk.copy_from_slice(&bytes[1..]),
                }
            }
        }
        out
    }

    /// Decodes a `width x height` image read back from the server.
    pub fn decode(
        &self,
        width: u32,
        height: u32,
        data: &[u8],
    ) -> Result<Picture, PixelFormatError> {
        let stride = self.stride(width);
        let bpp = self.bytes_per_pixel();
        if data.len() < stride * height as usize {
            return Err(PixelFormatError::ShortImage {
                width,
                height,
                got: data.len(),
                expected: stride * height as usize,
            });
        }
        let mut pixels = Vec::with_capacity((width * height) as usize);
        for y in 0..height as usize {
            let row = &data[y * stride..y * stride + width as usize * bpp];
            for chunk in row.chunks_exact(bpp) {
                let mut b = [0u8; 4];
                let v = match (bpp, self.msb_first) {
                    (4, false) => u32::from_le_bytes([chunk[0], chunk[1], chunk[2], chunk[3]]),
                    (4, true) => u32::from_be_bytes([chunk[0], chunk[1], chunk[2], chunk[3]]),
                    (_, false) => {
                        b[..3].copy_from_slice(chunk);
                        u32::from_le_bytes(b)
                    }
                    (_, true) => {
                        b[1..].copy_from_slice(chunk);
                        u32::from_be_bytes(b)
                    }
                };
                pixels.push(self.channels(v));
            }
        }
        Ok(Picture {
            width,
            height,
            data: pixels,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn formats() -> Vec<PixelFormat> {
        let mut out = Vec::new();
        for bits_per_pixel in [24, 32] {
            for msb_first in [false, true] {
                for shifts in [[16, 8, 0], [0, 8, 16]] {
                    out.push(PixelFormat {
                        visual: 1,
                        depth: 24,
                        bits_per_pixel,
                        scanline_pad: 32,
                        msb_first,
                        shifts,
                    });
                }
            }
        }
        out
    }

    #[test]
    fn encode_then_decode_is_exact_in_every_layout() {
        let mut picture = Picture::black(5, 3);
        for (i, px) in picture.data.iter_mut().enumerate() {
            *px = [i as u8 * 17, 255 - i as u8, (i as u8).wrapping_mul(91)];
        }
        for f in formats() {
            let bytes = f.encode_rows(&picture, 0, 3, |p| p);
            assert_eq!(bytes.len(), f.stride(5) * 3);
            assert_eq!(f.decode(5, 3, &bytes).unwrap(), picture, "{f:?}");
        }
    }

    #[test]
    fn rows_are_padded_and_short_data_is_an_error() {
        let f = formats()[0];
        // 5 pixels x 24 bits = 120 bits, padded to 128.
        assert_eq!(f.stride(5), 16);
        let e = f.decode(5, 3, &[0; 10]).unwrap_err().to_string();
        assert!(e.contains("expected 48"), "{e}");
    }

    #[test]
    fn little_endian_bgrx_puts_blue_first() {
        let f = PixelFormat {
            visual: 1,
            depth: 24,
            bits_per_pixel: 32,
            scanline_pad: 32,
            msb_first: false,
            shifts: [16, 8, 0],
        };
        let p = Picture {
            width: 1,
            height: 1,
            data: vec![[1, 2, 3]],
        };
        assert_eq!(f.encode_rows(&p, 0, 1, |p| p), vec![3, 2, 1, 0]);
    }
}
