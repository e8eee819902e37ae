//! The report's search: the 80-move rectangle descent.

use super::ctx::{Ctx, PixelData};
#[cfg(doc)]
use super::options::FitOptions;
use super::options::Step;
use crate::moments::Moments;
use crate::support::Support;

impl Ctx<'_> {
    /// The search's start for a pixel with normalised moments `n`: the left
    /// neighbour's rectangle `prev` where their normalised readings differ
    /// by less than [`FitOptions::paper_threshold`], else the whole patch.
    pub(super) fn paper_start(&self, n: &Moments, prev: Option<&(Moments, Support)>) -> Support {
        match prev {
            Some((np, sp)) => {
                let diff = n
                    .as_array()
                    .iter()
                    .zip(np.as_array())
                    .map(|(a, b)| a - b)
                    .collect::<Vec<_>>();
                let max_diff = self
                    .basis
                    .rows
                    .iter()
                    .map(|row| row.iter().zip(&diff).map(|(a, b)| a * b).sum::<f64>().abs())
                    .fold(0.0, f64::max);
                if max_diff < self.opts.paper_threshold {
                    *sp
                } else {
                    self.whole
                }
            }
            None => self.whole,
        }
    }

    /// The squared-error rectangle search of the report from `start`.
    pub(super) fn paper_search(
        &self,
        d: &PixelData,
        r: f64,
        start: Support,
        step: Step,
    ) -> (Support, f64) {
        let (sx, sy) = (
            step.pixels(self.frame.w) as i32,
            step.pixels(self.frame.h) as i32,
        );
        let (w, h) = (self.frame.w as i32, self.frame.h as i32);
        let mut cur = start;
        let mut cur_e = self.residual(d, r, cur);
        let max_iter = 4 * (w / sx + h / sy) + 16;
        for _ in 0..max_iter {
            let mut best = (cur, cur_e);
            for code in 1..81 {
                // Each side moves by -1, 0 or +1 steps: base-3 digits of `code`.
                let dir = |k: u32| (code / 3i32.pow(k)) % 3 - 1;
                let x0 = (cur.x0 as i32 + dir(0) * sx).clamp(0, w);
                let x1 = (cur.x1 as i32 + dir(1) * sx).clamp(0, w);
                let y0 = (cur.y0 as i32 + dir(2) * sy).clamp(0, h);
                let y1 = (cur.y1 as i32 + dir(3) * sy).clamp(0, h);
                if x0 >= x1 || y0 >= y1 {
                    continue;
                }
                let cand = Support {
                    x0: x0 as u16,
                    x1: x1 as u16,
                    y0: y0 as u16,
                    y1: y1 as u16,
                };
                if cand == cur {
                    continue;
                }
                let e = self.residual(d, r, cand);
                if e < best.1 {
                    best = (cand, e);
                }
            }
            if best.0 == cur {
                break;
            }
            (cur, cur_e) = best;
        }
        (cur, cur_e)
    }
}
