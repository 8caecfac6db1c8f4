//! Transfer curves: the sRGB curve through a LUT, or linear.
