//! Per-pixel marks (a small value per pixel) that are all cleared in constant time: each mark
//! carries the number of the frame it was set in, so a new frame starts with none set without
//! touching the buffer (edge following and the depth filter look at a few hundred pixels of a
//! frame, not all of them).

use std::cell::Cell;

/// Bits of a stamp that hold the value; the others hold the frame number.
const VALUE_BITS: u32 = 2;
/// The largest frame number before the buffer is cleared for real.
const LAST_FRAME: u16 = u16::MAX >> VALUE_BITS;

/// Marks with values 0..=3, 0 for a pixel not marked in this frame. Setting a mark takes
/// `&self`, so a filter asked through `&dyn Fn` can remember its answers.
#[derive(Default)]
pub(crate) struct Marks {
    frame: u16,
    stamps: Vec<Cell<u16>>,
}

impl Marks {
    /// Unmarks every pixel, for a frame of `len` pixels.
    pub fn clear(&mut self, len: usize) {
        if self.stamps.len() != len || self.frame == LAST_FRAME {
            self.stamps.clear();
            self.stamps.resize(len, Cell::new(0));
            self.frame = 0;
        }
        self.frame += 1;
    }

    /// The mark of pixel `i`, 0 if none.
    pub fn get(&self, i: usize) -> u8 {
        let stamp = self.stamps[i].get();
        if stamp >> VALUE_BITS == self.frame {
            (stamp & ((1 << VALUE_BITS) - 1)) as u8
        } else {
            0
        }
    }

    /// Marks pixel `i` with `value` (0..=3; 0 unmarks).
    pub fn set(&self, i: usize, value: u8) {
        debug_assert!(value < 1 << VALUE_BITS);
        self.stamps[i].set((self.frame << VALUE_BITS) | u16::from(value));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clearing_forgets_every_mark_through_the_frame_counter_wrapping() {
        let mut marks = Marks::default();
        marks.clear(10);
        marks.set(3, 2);
        marks.set(4, 1);
        marks.set(4, 0);
        assert_eq!((0..10).map(|i| marks.get(i)).collect::<Vec<_>>(), {
            let mut v = vec![0; 10];
            v[3] = 2;
            v
        });
        for frame in 0..3 * u32::from(LAST_FRAME) {
            marks.clear(10);
            assert_eq!(marks.get(3), 0, "frame {frame}");
            marks.set(3, 3);
            assert_eq!(marks.get(3), 3);
        }
        marks.clear(12);
        assert!((0..12).all(|i| marks.get(i) == 0));
    }
}
