//! Synthetic recordings with ground truth: a known scene through known optics and a sensor model.
