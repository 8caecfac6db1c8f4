//! Quality reports: demosaic CPSNR on Kodak24, denoise PSNR, colour error, AWB angular error.

pub mod colour;
pub mod demosaic;
pub mod denoise;
