//! Where an 8-bit shot's clipped regions are, block by block: a JPEG
//! spreads a clipped region's error over its coded block (the DCT's
//! ringing, subsampled chroma), so the unclipped-looking levels around a
//! lamp or a sun are not the scene's. Ratio estimation and curve recovery
//! keep such samples apart.

/// Side of the square blocks in which clipping is looked for: a JPEG's
/// minimum coded unit with 4:2:0 chroma (16 x 16 pixels, aligned to the
/// frame's corner as the coder's are).
pub(crate) const CLIP_BLOCK: usize = 16;

/// Which blocks of [`CLIP_BLOCK`] pixels of one shot hold a clipped sample.
/// Linear (raw) shots have no such spread: nothing is flagged.
pub(crate) struct ClipBlocks {
    width: usize,
    blocks_x: usize,
    flagged: Vec<bool>,
}

impl ClipBlocks {
    /// Nothing flagged.
    pub(crate) fn none(width: usize) -> ClipBlocks {
        ClipBlocks {
            width,
            blocks_x: width.div_ceil(CLIP_BLOCK),
            flagged: Vec::new(),
        }
    }

    /// The blocks of interleaved RGB `data8` (`width` x `height`) holding a
    /// sample whose level `clips[c][z]` says is clipped.
    pub(crate) fn of(
        data8: &[u8],
        (width, height): (usize, usize),
        clips: &[[bool; 256]; 3],
    ) -> ClipBlocks {
        if data8.is_empty() || width == 0 {
            return ClipBlocks::none(width);
        }
        let blocks_x = width.div_ceil(CLIP_BLOCK);
        let blocks_y = height.div_ceil(CLIP_BLOCK);
        let mut flagged = vec![false; blocks_x * blocks_y];
        for (y, row) in data8.chunks_exact(3 * width).enumerate() {
            let flags = &mut flagged[(y / CLIP_BLOCK) * blocks_x..][..blocks_x];
            for (flag, run) in flags.iter_mut().zip(row.chunks(3 * CLIP_BLOCK)) {
                if !*flag {
                    *flag = run.chunks_exact(3).any(|px| {
                        clips[0][px[0] as usize]
                            || clips[1][px[1] as usize]
                            || clips[2][px[2] as usize]
                    });
                }
            }
        }
        ClipBlocks {
            width,
            blocks_x,
            flagged,
        }
    }

    /// Whether pixel `p` lies in a block with a clipped sample.
    #[inline]
    pub(crate) fn near(&self, p: usize) -> bool {
        !self.flagged.is_empty()
            && self.flagged
                [(p / self.width / CLIP_BLOCK) * self.blocks_x + (p % self.width) / CLIP_BLOCK]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clipped_sample_flags_its_block_and_no_other() {
        let (w, h) = (40, 20);
        let mut data = vec![100u8; 3 * w * h];
        // Pixel (x 17, y 3), blue channel, clipped: block (1, 0).
        data[3 * (3 * w + 17) + 2] = 255;
        let mut clips = [[false; 256]; 3];
        clips[2][255] = true;
        let b = ClipBlocks::of(&data, (w, h), &clips);
        assert!(b.near(3 * w + 17) && b.near(16) && b.near(15 * w + 31));
        assert!(!b.near(15) && !b.near(32) && !b.near(16 * w + 17));
        // A clipped level of another channel's table does not count.
        let mut red_only = [[false; 256]; 3];
        red_only[0][255] = true;
        assert!(!ClipBlocks::of(&data, (w, h), &red_only).near(3 * w + 17));
        assert!(!ClipBlocks::none(w).near(0));
    }
}
