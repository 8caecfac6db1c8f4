//! White balance: gains from metadata, manual, or estimated from the image.
