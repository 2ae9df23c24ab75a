"""Synthetic SemanticKITTI-format sequences: procedural streets, occluders, a simulated HDL-64E.

`layout` builds a random world (roads, sidewalks, parking, terrain, buildings, walls, fences, trees,
parked cars, poles, mild slopes); `raycast` scans it; `groundtruth` writes the voxel files from the
world's true surfaces; `writer` puts whole sequences on disk in the layout `terrain.data.kitti` reads.
"""
