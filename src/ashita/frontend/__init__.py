"""RGB-D frontend: frames -> class-agnostic segments -> features -> 3D primitives (docs/method.md, section 2).

Modules: `sequence` (input layout and validation), `segment` (gt / graph / sam), `features`
(gt-text / clip), `keypoints` (orb / lightglue), `geometry` (back-projection, robust boxes),
`association` (Hungarian association and merging), `optimise` (GTSAM factor graph), `pipeline`
(the run and its config), `render` (synthetic RGB-D), `synthetic` (PrimitiveSet -> render ->
frontend -> scene). OpenCV, GTSAM, scikit-image and torch are imported only when used.
"""
