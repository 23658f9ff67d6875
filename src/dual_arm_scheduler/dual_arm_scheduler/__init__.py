"""Cooperative mTSP scheduling of a dual-arm cell: cost models, allocators, baselines, nodes."""
