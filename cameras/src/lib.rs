//! A shoot's cameras and their plates: reading and writing plates with their bit depth, and
//! undistorting them to the pinhole cameras the renderer uses (docs/conventions.md,
//! "Undistortion").
