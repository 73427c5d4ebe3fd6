"""``Sam2MaskSource``: SAM 2's video predictor behind the :class:`~.base.MaskSource` interface (optional).

SAM 2 (Meta, Apache 2.0; ``pip install 'uapose[sam2]'``) segments an object through a video from one
prompt: here frame 0's mask. Its public video API reads a whole video folder up front; the online loop
hands frames over one at a time, so this adapter keeps SAM 2's inference state itself: frame 0 goes
through ``init_state`` (from a one-image folder) and ``add_new_mask``, and each later frame is appended
to the state's image list and run through the predictor's single-frame step, which attends to the
memory of the conditioning frame and the last ``num_maskmem`` frames. Older frames' outputs, images and
features are dropped so memory stays flat on long videos. The steps used are SAM 2 1.1's
(``_run_single_frame_inference``, ``_get_orig_video_res_output``): the dependency is pinned to 1.1.

The user gives the checkpoint file and its config; nothing is downloaded at run time. The pose
engine's prior is not used (SAM 2 needs none), but a mask whose area changes more than
``collapse_ratio`` times in one frame is replaced by the prior as the built-in tracker does
(``MaskInfo.collapsed``). ``docs/masks.md`` has the set-up; accuracy figures come from the built-in
tracker only (no SAM 2 weights on this project's machines).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from ..sequence import Frame
from .base import MaskInfo, check_first_mask

DEFAULT_CONFIG = "configs/sam2.1/sam2.1_hiera_t.yaml"
"""SAM 2.1 tiny: the config of the ``sam2.1_hiera_tiny.pt`` checkpoint."""

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
"""SAM 2's input normalisation (its ``load_video_frames`` defaults)."""


def _import_sam2():
    try:
        from sam2.build_sam import build_sam2_video_predictor
    except ImportError as e:
        raise ImportError(
            "mask source 'sam2': the sam2 package is not installed (pip install 'uapose[sam2]'; on a CPU-only "
            "machine see docs/masks.md, 'SAM 2')") from e
    return build_sam2_video_predictor


class Sam2MaskSource:
    """:class:`~.base.MaskSource` running SAM 2's video predictor frame by frame.

    Args:
        checkpoint: a SAM 2 checkpoint file (``.pt``); None builds the network with random weights
            (only for testing the plumbing: its masks mean nothing).
        config: the checkpoint's Hydra config name inside the sam2 package.
        device: torch device ("cpu", "cuda").
        image_size: override of the network's input side (default: the config's, 1024); smaller is
            faster and coarser.
        collapse_ratio: area change (either way) in one frame that counts as a collapse.
        keep_frames: past frames whose outputs stay in the state (at least the memory size, 7).
    """

    name = "sam2"

    def __init__(self, checkpoint: str | Path | None, config: str = DEFAULT_CONFIG, device: str = "cpu",
                 image_size: int | None = None, collapse_ratio: float = 3.0, keep_frames: int = 16) -> None:
        build = _import_sam2()
        if checkpoint is not None and not Path(checkpoint).is_file():
            raise FileNotFoundError(f"--sam2-checkpoint: {checkpoint}: no such file (download a SAM 2 checkpoint "
                                    "first; docs/masks.md)")
        if collapse_ratio <= 1.0:
            raise ValueError(f"collapse_ratio: must be > 1, got {collapse_ratio}")
        overrides = [f"++model.image_size={int(image_size)}"] if image_size else []
        try:
            from sam2 import _C  # noqa: F401  SAM 2's compiled extension, which its hole filling needs
        except ImportError:
            overrides.append("++model.fill_hole_area=0")  # without it SAM 2 warns on every frame
        self.predictor = build(config, ckpt_path=None if checkpoint is None else str(checkpoint), device=device,
                               hydra_overrides_extra=overrides)
        if "++model.fill_hole_area=0" in overrides:
            self.predictor.fill_hole_area = 0  # SAM 2's builder sets its own value after the overrides
        self.collapse_ratio = float(collapse_ratio)
        self.keep_frames = max(int(keep_frames), int(getattr(self.predictor, "num_maskmem", 7)) + 1)
        self._state: dict | None = None
        self._t = 0
        self._area = 0

    def _image(self, rgb: np.ndarray):
        """(3, S, S) float tensor: ``rgb`` (H, W, 3) uint8 resized to the network side and normalised."""
        import cv2
        import torch

        s = int(self.predictor.image_size)
        x = cv2.resize(rgb, (s, s), interpolation=cv2.INTER_LINEAR).astype(np.float32) / 255.0
        x = (x - IMAGENET_MEAN) / IMAGENET_STD
        return torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))

    def start(self, frame0: Frame, mask0: np.ndarray) -> None:
        import cv2
        import torch

        m = check_first_mask(frame0, mask0)
        with tempfile.TemporaryDirectory(prefix="uapose_sam2_") as tmp:
            # init_state reads a folder of <index>.jpg; the exact frame replaces the JPEG right after.
            cv2.imwrite(str(Path(tmp) / "0.jpg"), cv2.cvtColor(frame0.rgb, cv2.COLOR_RGB2BGR))
            with torch.inference_mode():
                state = self.predictor.init_state(tmp)
        state["images"] = [self._image(frame0.rgb)]
        state["cached_features"] = {}
        with torch.inference_mode():
            self.predictor.add_new_mask(state, frame_idx=0, obj_id=1, mask=torch.from_numpy(m))
            self.predictor.propagate_in_video_preflight(state)
        self._state, self._t, self._area = state, 0, int(m.sum())

    def mask(self, frame: Frame, prior: np.ndarray | None = None, prior_depth: np.ndarray | None = None,
             prior_unseen: np.ndarray | None = None) -> tuple[np.ndarray, MaskInfo]:
        import torch

        if self._state is None:
            raise RuntimeError("Sam2MaskSource.mask: call start(frame0, mask0) first")
        t0 = time.perf_counter()
        state, p = self._state, self.predictor
        h, w = state["video_height"], state["video_width"]
        if frame.rgb.shape[:2] != (h, w):
            raise ValueError(f"frame {frame.name!r}: size {frame.rgb.shape[1]}x{frame.rgb.shape[0]} differs from "
                             f"frame 0's {w}x{h}")
        self._t += 1
        t = self._t
        state["images"].append(self._image(frame.rgb))
        state["num_frames"] = t + 1
        out_dict = state["output_dict_per_obj"][0]
        with torch.inference_mode():
            current, low_res = p._run_single_frame_inference(
                inference_state=state, output_dict=out_dict, frame_idx=t, batch_size=1, is_init_cond_frame=False,
                point_inputs=None, mask_inputs=None, reverse=False, run_mem_encoder=True)
            out_dict["non_cond_frame_outputs"][t] = current
            state["frames_tracked_per_obj"][0][t] = {"reverse": False}
            _, video_res = p._get_orig_video_res_output(state, low_res)
        est = (video_res[0, 0] > 0).cpu().numpy()
        self._forget(t)
        area = int(est.sum())
        ratio = area / max(self._area, 1)
        collapsed = area == 0 or ratio > self.collapse_ratio or ratio < 1.0 / self.collapse_ratio
        out, fallback = est, None
        if collapsed and prior is not None and prior.any():
            out, fallback = np.asarray(prior, bool), "prior"
        if out.any():
            self._area = int(out.sum())
        info = MaskInfo(source=self.name, area=int(out.sum()), area_ratio=float(ratio), collapsed=collapsed,
                        fallback=fallback, ms=1000.0 * (time.perf_counter() - t0))
        return out, info

    def _forget(self, t: int) -> None:
        """Drop what frames older than ``keep_frames`` left in the state (frame 0, the prompt, stays)."""
        old = t - self.keep_frames
        if old <= 0:
            return
        state = self._state
        state["output_dict_per_obj"][0]["non_cond_frame_outputs"].pop(old, None)
        state["images"][old] = None
        state["cached_features"].pop(old, None)
