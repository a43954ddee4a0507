//! Synthetic shoots with ground truth (issue: datasets-synthetic). Not yet built.
