//! Seed derivation: one SplitMix64 for every stream a run draws from, so that the streams of
//! one seed (the MPC sampler, goal draws, the environment, each behaviour's trainer) never
//! coincide.

/// SplitMix64: decorrelates derived seeds.
pub(crate) fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A seed derived from `base` and `tag` (behaviour training); different tags give unrelated
/// streams.
pub(crate) fn derive_seed(base: u64, tag: u64) -> u64 {
    splitmix(base ^ splitmix(tag.wrapping_add(0x5EED)))
}

/// The seed of stream `stream` of task seed `seed`: the `stream`-th output of the SplitMix64
/// sequence that starts at `seed`.
pub(crate) fn seed_for(seed: u64, stream: u64) -> u64 {
    splitmix(seed.wrapping_add(stream.wrapping_mul(0x9E37_79B9_7F4A_7C15)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values() {
        // SplitMix64's published first output for state 0.
        assert_eq!(splitmix(0), 0xE220_A839_7B1D_CDAF);
        // Stream k of seed s is the (k+1)-th output of the generator seeded with s.
        assert_eq!(seed_for(0, 0), splitmix(0));
        assert_eq!(
            seed_for(7, 3),
            splitmix(7_u64.wrapping_add(3_u64.wrapping_mul(0x9E37_79B9_7F4A_7C15)))
        );
        assert_ne!(derive_seed(1, 0), derive_seed(1, 1));
    }
}
