"""Building blocks used by more than one part of the package (QtOpt, the TD3/SAC baselines): no imports from them."""
