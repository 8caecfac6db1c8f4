//! Chessboard detection and camera calibration (Zhang initialisation, Levenberg-Marquardt).
