//! Undistortion and rectification through a precomputed fixed-point map.
