//! Demosaicing: bilinear, Malvar-He-Cutler, and a high-quality method.
