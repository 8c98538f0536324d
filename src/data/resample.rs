//! Resampling of object-pair clouds to the network's fixed point count.
//!
//! More points than the target: a seeded uniform random subset without replacement
//! (the paper's "uniform sampling"), kept in original order so that object order is
//! stable. Fewer: padded. The paper pads with zeros, which puts fake points at the
//! origin of the camera frame; our default repeats randomly chosen real points instead
//! (no fake geometry, no label for points that do not exist). `Padding::Zeros` gives
//! paper parity: padded points are `(0, 0, 0, flag 0)`.

use rand::{seq::index, RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

pub use crate::nn::input::is_pad;
use crate::{Error, Result};

/// How clouds with fewer points than the target are filled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Padding {
    /// Repeat randomly chosen real points (default).
    #[default]
    Repeat,
    /// Zero points, as in the paper's code.
    Zeros,
}

/// Source index of every output point; `None` is a zero pad point.
///
/// Deterministic for `(available, target, padding, seed)`.
pub fn resample_indices(
    available: usize,
    target: usize,
    padding: Padding,
    seed: u64,
) -> Result<Vec<Option<usize>>> {
    if available == 0 {
        return Err(Error::Invalid("cannot resample an empty cloud".into()));
    }
    if target == 0 {
        return Err(Error::Invalid("resampling target is 0 points".into()));
    }
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    if available >= target {
        let mut chosen = index::sample(&mut rng, available, target).into_vec();
        chosen.sort_unstable();
        return Ok(chosen.into_iter().map(Some).collect());
    }
    let mut out: Vec<Option<usize>> = (0..available).map(Some).collect();
    match padding {
        Padding::Repeat => {
            out.extend((available..target).map(|_| Some(rng.random_range(0..available))))
        }
        Padding::Zeros => out.resize(target, None),
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subset_pad_and_determinism() {
        let down = resample_indices(5000, 2400, Padding::Repeat, 3).unwrap();
        assert_eq!(down.len(), 2400);
        let idx: Vec<usize> = down.iter().map(|i| i.unwrap()).collect();
        assert!(idx.windows(2).all(|w| w[0] < w[1]), "sorted, no repeats");
        assert!(*idx.last().unwrap() < 5000);
        assert_eq!(
            down,
            resample_indices(5000, 2400, Padding::Repeat, 3).unwrap()
        );
        assert_ne!(
            down,
            resample_indices(5000, 2400, Padding::Repeat, 4).unwrap()
        );

        let rep = resample_indices(100, 2400, Padding::Repeat, 1).unwrap();
        assert!(rep[..100].iter().enumerate().all(|(i, s)| *s == Some(i)));
        assert!(rep[100..].iter().all(|s| s.is_some_and(|s| s < 100)));
        let zeros = resample_indices(100, 2400, Padding::Zeros, 1).unwrap();
        assert!(zeros[100..].iter().all(|s| s.is_none()));
        assert!(resample_indices(0, 10, Padding::Repeat, 0).is_err());
        assert!(resample_indices(10, 0, Padding::Repeat, 0).is_err());
    }
}
