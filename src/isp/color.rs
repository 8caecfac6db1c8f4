//! Colour correction: camera-native RGB to linear sRGB from the DNG colour matrices.
