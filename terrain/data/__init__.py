"""Data: SemanticKITTI reader, synthetic worlds in the same layout, training targets, masks, cache.

Data flows one way: files on disk (`kitti`, `voxels`) -> ground truth G (`ground_truth`) -> targets
X, G, Y and masks (`targets`, `masks`, `bev`) -> the per-frame cache the trainer reads (`cache`).
`synth` writes whole sequences that the reader loads unchanged.
"""
