"""The contract between training and serving.

Everything the service needs to run a model, and nothing it does not: the binary scan format,
the preprocessing that turns a raw scan into the network's fixed-size input, and the schema of a
model store manifest, and the geometric baseline a manifest may fuse with the network's points.
Training imports this package to *write* models; the service imports it to *read* and run them. It
depends on numpy and fpsample, and on scipy for the baseline (loaded when it first runs); no torch,
no training code.
"""

from terrain_spec.fusion import FusionSpec, baseline_evidence, baseline_points, fuse
from terrain_spec.manifest import MANIFEST_FORMAT_VERSION, ManifestError, ModelManifest, TensorSpec, sha256_file
from terrain_spec.preprocess import Preprocessed, PreprocessError, PreprocessSpec, preprocess
from terrain_spec.scan import SCAN_FIELDS_XYZ, SCAN_FIELDS_XYZI, ScanFormatError, decode_scan, encode_scan

__all__ = [
    "MANIFEST_FORMAT_VERSION",
    "FusionSpec",
    "SCAN_FIELDS_XYZ",
    "SCAN_FIELDS_XYZI",
    "ManifestError",
    "ModelManifest",
    "PreprocessError",
    "PreprocessSpec",
    "Preprocessed",
    "ScanFormatError",
    "TensorSpec",
    "baseline_evidence",
    "baseline_points",
    "decode_scan",
    "encode_scan",
    "fuse",
    "preprocess",
    "sha256_file",
]
