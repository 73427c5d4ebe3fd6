"""Pose estimation: hypotheses, render-and-compare refinement, uncertainty-aware selection, tracking (SPEC section 3)."""
