//! RAW decoding (DNG via rawler, then rawloader) and the DNG writer used by `synth`.
