"""The ``cpu`` preset's grasp success network: g(I_0, I_t, v) through a learned pointer.

At the data one machine collects (thousands of attempts), the paper's Fig. 3 network
does not learn where a motion v_t leads: one success bit per attempt is too weak a signal
to teach the hand-eye mapping, and a tiled v added to local convolutions gives the
network no easy way to point at the image location a motion ends at
(docs/notes/learning-history.md). This network makes that mapping an explicit,
separately supervised part:

``locate``
    a forward model of the gripper in the image: from (I_0, I_t) and v, the pixel where
    the pose p_t + v appears (a small CoordConv net; v is added, after one MLP, to its
    16x16 map). Trained on the pixel of p_T projected with the camera calibration
    recorded with simulated data: a *training label only*, never an input.
``score``
    a success head that reads the ``patch_size`` patch of I_0 (the bin without the arm;
    with ``patch_images="both"`` of I_0 and I_t, which shows what the arm has pushed)
    at that pixel, a spatial transformer (:func:`torch.nn.functional.grid_sample`),
    together with v's change of yaw.

At inference the network is g(I_0, I_t, v): images and the motion, no calibration,
as the paper's. ``trunk`` runs the images once per observation, ``head`` scores N
commands in one batched call (the servo's CEM), as :class:`GraspNet` does. Its objective
(:meth:`PointerGraspNet.loss`): the success cross-entropy with teacher forcing, the
forward model's pixel error and the dense readout's error.
"""

from __future__ import annotations

import math
from typing import ClassVar, NamedTuple, overload

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from handeye.model.config import MOTION_DIM, ModelConfig
from handeye.model.objective import Batch, Loss, Objective, masked_mean, success_loss


class PointerFeatures(NamedTuple):
    """What :meth:`PointerGraspNet.trunk` keeps of an image pair, for any number of
    motions: ``map`` (B, C, s/4, s/4), the joint map; ``images`` (B, 3|4 (x2), s, s), those the
    patches come from; ``frame`` (B, 11), the projective forward model's q and A, which
    depend on the images alone (None with the MLP forward model), with ``head_yaw:
    gripper`` (B, 13): then also its estimate of the gripper's yaw in I_t, (cos 2y,
    sin 2y) unnormalised."""

    map: Tensor
    images: Tensor
    frame: Tensor | None


class PointerOutputs(NamedTuple):
    """A training pass: ``logits`` (B,); ``pixels`` (B, 1, 2), the predicted pixel of
    p_T; ``dense`` (B, K) readout or None; ``yaw`` (B, 2), the estimate of the gripper's
    yaw in I_t (``head_yaw: gripper``) or None."""

    logits: Tensor
    pixels: Tensor
    dense: Tensor | None
    yaw: Tensor | None = None


def _block(c_in: int, c_out: int, stride: int) -> nn.Sequential:
    """3x3 conv -> group norm (batch-size independent, as the servo scores one image) ->
    ReLU."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride, 1), nn.GroupNorm(4, c_out), nn.ReLU(inplace=True)
    )


def coordinates(b: int, h: int, w: int, like: Tensor) -> Tensor:
    """(b, 2, h, w): x and y of each cell in [-1, 1] (CoordConv's extra channels)."""
    ys = torch.linspace(-1, 1, h, device=like.device, dtype=like.dtype)
    xs = torch.linspace(-1, 1, w, device=like.device, dtype=like.dtype)
    grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"))
    return grid.unsqueeze(0).expand(b, 2, h, w)


def soft_argmax(heat: Tensor) -> Tensor:
    """heat: (B, 1, h, w) logits -> (B, 2): the expected (x, y) of the cells' centres under
    the softmax over the map, in [-1, 1] with the map's edges at +-1 (as :func:`patches`
    reads pixels)."""
    b, _, h, w = heat.shape
    weights = torch.softmax(heat.reshape(b, h * w).float(), 1).reshape(b, h, w)
    xs = torch.linspace(-1 + 1 / w, 1 - 1 / w, w, device=heat.device)
    ys = torch.linspace(-1 + 1 / h, 1 - 1 / h, h, device=heat.device)
    out = torch.stack([(weights.sum(1) * xs).sum(1), (weights.sum(2) * ys).sum(1)], 1)
    return out.to(heat.dtype)


def patches(images: Tensor, centers: Tensor, size: int, axes: Tensor | None = None) -> Tensor:
    """images: (B, C, S, S); centers: (B, N, 2) in [-1, 1] (x right, y down, the image's
    edges at +-1) -> (B * N, C, size, size): for each image its N axis-aligned patches of
    ``size`` pixels centred there (the border repeated past the edges), or with ``axes``
    (B, N, 2, 2) the parallelograms whose columns are the image's offsets, in [-1, 1]
    units, from a patch's centre to the middle of its right and its bottom edge. One
    sampling call per image reads all its patches (the grids stacked), with no copy of
    the image per patch."""
    b, channels, s, _ = images.shape
    n = centers.shape[1]
    if axes is None and not torch.is_grad_enabled() and bool(centers.isfinite().all()):
        return _shifted_crops(images, centers, size)
    theta = torch.zeros(b * n, 2, 3, device=images.device, dtype=images.dtype)
    if axes is None:
        theta[:, 0, 0] = theta[:, 1, 1] = size / s
    else:
        theta[:, :, :2] = axes.reshape(b * n, 2, 2)
    theta[:, :, 2] = centers.reshape(b * n, 2)
    grid = F.affine_grid(theta, [b * n, channels, size, size], align_corners=False)
    out = F.grid_sample(
        images, grid.reshape(b, n * size, size, 2), align_corners=False, padding_mode="border"
    )  # (B, C, N * size, size)
    out = out.reshape(b, channels, n, size, size).transpose(1, 2)
    return out.reshape(b * n, channels, size, size)


def _shifted_crops(images: Tensor, centers: Tensor, size: int) -> Tensor:
    """:func:`patches` without ``axes``, where nothing needs a gradient (inference): an
    axis-aligned patch of image pixels is the image shifted by one fraction of a pixel,
    so each patch is the bilinear blend, with one pair of weights, of a (size + 1)-pixel
    square of the image with its border repeated (``padding_mode="border"``), cut from a
    strided view instead of sampled pixel by pixel. images: (B, C, S, S); centers: (B,
    N, 2) finite -> (B * N, C, size, size), the values of :func:`patches` to float
    rounding (its weights come from each pixel's sampling point)."""
    b, channels, s, _ = images.shape
    n = centers.shape[1]
    # pixel j of a patch samples image pixel j + ((c + 1) s - size) / 2 (align_corners
    # False); past the border by more than a patch, every pixel is the border's
    start = ((centers.float() + 1) * s - size) / 2  # (B, N, 2): x, y
    corner = start.floor()
    frac = start - corner
    pad = size + 1
    first = (corner.long() + pad).clamp(0, s + pad - 1)  # in the padded image
    padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
    windows = padded.unfold(2, size + 1, 1).unfold(3, size + 1, 1)  # (B, C, Y, X, k, k)
    batch = torch.arange(b, device=images.device)[:, None]
    # (B, N, k, k, C), channels last: the layout the convolutions of a channels-last
    # image take (the predictor's), in float32 for the blend
    square = windows.permute(0, 2, 3, 4, 5, 1)[batch, first[..., 1], first[..., 0]].float()
    fx = frac[..., 0, None, None, None]
    fy = frac[..., 1, None, None, None]
    rows = square[:, :, :-1] + fy * (square[:, :, 1:] - square[:, :, :-1])
    out = rows[:, :, :, :-1] + fx * (rows[:, :, :, 1:] - rows[:, :, :, :-1])
    out = out.to(images.dtype).reshape(b * n, size, size, channels).permute(0, 3, 1, 2)
    return out if images.is_contiguous(memory_format=torch.channels_last) else out.contiguous()


def doubled(yaw: Tensor) -> Tensor:
    """yaw (B,) radians -> (B, 2) float32: (cos 2y, sin 2y), alike for a parallel
    gripper's two yaws a half turn apart."""
    return torch.stack([torch.cos(2 * yaw), torch.sin(2 * yaw)], 1).float()


class PointerGraspNet(nn.Module):
    """g(I_0, I_t, v): logits of p(success), and the pixel v leads to."""

    #: its samples need the pixel labels of ``GraspSamples(pixels=True)``
    locates: ClassVar[bool] = True

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if config.architecture != "pointer":
            raise ValueError(f"PointerGraspNet: architecture must be 'pointer', got {config}")
        self.config = config
        c, s, p = config.filters, config.crop_size, config.patch_size
        self.patch_frames = 2 if config.patch_images == "both" else 1
        self.image_channels = config.channels  # per image: 3 (RGB) or 4 (RGB-D)
        self.image_layers = nn.Sequential(  # (B, 2 * 3|4 + 2, s, s) -> (B, c, s/4, s/4)
            _block(2 * self.image_channels + 2, c, 2), _block(c, c, 2), _block(c, c, 1)
        )
        self.projective = config.forward_model == "projective"
        self.gripper_yaw = config.head_yaw == "gripper"
        self.gripper_frame = config.patch_frame == "gripper"
        frame = 11 + 2 * self.gripper_yaw  # q (2), A (9), the yaw estimate (2)
        if not self.projective:
            self.motor = nn.Sequential(
                nn.Linear(MOTION_DIM, c), nn.ReLU(inplace=True), nn.Linear(c, c)
            )
        self.locator = nn.Sequential(  # (B*N, c + 2, s/4, s/4) -> (B*N, 2), projective (B, 11)
            _block(c + 2, c, 2),
            _block(c, c, 2),
            nn.Flatten(),
            nn.Linear(c * (s // 16) ** 2, config.fc_units),
            nn.ReLU(inplace=True),
            nn.Linear(config.fc_units, frame if self.projective else 2),
        )
        self.gripper_map = (  # (B, c + 2, s/4, s/4) -> (B, 1, s/4, s/4): q's soft-argmax
            nn.Sequential(nn.Conv2d(c + 2, c, 3, 1, 1), nn.ReLU(inplace=True), nn.Conv2d(c, 1, 1))
            if config.gripper_pixel == "heatmap"
            else None
        )
        self.patch_layers = nn.Sequential(  # (B*N, 3|4 (x2), p, p) -> (B*N, c * (p/4)^2)
            _block(self.image_channels * self.patch_frames, c, 1),
            _block(c, c, 2),
            _block(c, c, 2),
            nn.Flatten(),
        )
        self.success = nn.Sequential(
            nn.Linear(c * (p // 4) ** 2 + 2 + 2 * self.gripper_yaw, config.fc_units),
            nn.ReLU(inplace=True),
            nn.Linear(config.fc_units, 1),
        )
        features = c * (p // 4) ** 2
        self.dense_head = nn.Linear(features, 1) if config.dense_readout else None
        gain = torch.ones(MOTION_DIM)
        gain[:3] = 1.0 / config.motion_scale
        self.motion_gain: Tensor
        self.register_buffer("motion_gain", gain, persistent=False)  # from the config

    def trunk(self, images: Tensor) -> PointerFeatures:
        """images: (B, 6 | 8, s, s) normalised, I_0 first (RGB, or RGB-D with
        ``image_channels: rgbd``) -> their features: the joint map, the images the patches
        come from (I_0, or I_0 and I_t with ``patch_images="both"``) and the projective
        forward model's frame."""
        b, _, h, w = images.shape
        fmap = self.image_layers(torch.cat([images, coordinates(b, h, w, images)], 1))
        frame = None
        if self.projective:
            _, _, fh, fw = fmap.shape
            joined = torch.cat([fmap, coordinates(b, fh, fw, fmap)], 1)
            frame = self.locator(joined)
            if self.gripper_map is not None:  # q from the heatmap, A from the FC
                frame = torch.cat([soft_argmax(self.gripper_map(joined)), frame[:, 2:]], 1)
        return PointerFeatures(fmap, images[:, : self.image_channels * self.patch_frames], frame)

    def locate(self, features: PointerFeatures, motions: Tensor) -> Tensor:
        """motions: (B, N, 5) encoded, metres -> (B, N, 2): the predicted pixel of the
        pose each motion leads to, in the crop's [-1, 1] coordinates (x right, y down)."""
        fmap, qa = features.map, features.frame
        b, c, h, w = fmap.shape
        n = motions.shape[1]
        if qa is not None:  # projective: q and A from the images once, each motion's pixel
            return self._projected(qa, motions)[0]
        m = self.motor(motions * self.motion_gain)  # (B, N, C)
        joined = (fmap.unsqueeze(1) + m[..., None, None]).reshape(b * n, c, h, w)
        joined = torch.cat([joined, coordinates(b * n, h, w, joined)], 1)
        out: Tensor = self.locator(joined)
        return out.reshape(b, n, 2)

    def _projected(self, qa: Tensor, motions: Tensor) -> tuple[Tensor, Tensor]:
        """The projective forward model: q and A (B, 11+), motions (B, N, 5) -> each
        motion's pixel (B, N, 2) and the depth of its end relative to the gripper's
        (B, N, 1), > 0."""
        a = qa[:, 2:11].reshape(-1, 3, 3)
        moved = torch.einsum("bij,bnj->bni", a, motions[..., :3]) / self.config.motion_scale
        depth = (1 + moved[..., 2:]).clamp(min=0.1)
        return (qa[:, None, :2] + moved[..., :2]) / depth, depth

    def score(
        self, features: PointerFeatures, motions: Tensor, pixels: Tensor, yaw: Tensor | None = None
    ) -> Tensor:
        """Logits (B, N) of the patches at ``pixels`` (B, N, 2) with each motion's yaw
        (:meth:`yaw_inputs`; ``yaw`` (B,), the gripper's yaw at I_t where known, in
        training)."""
        yaws = self.yaw_inputs(features, motions, yaw)
        axes = self.patch_axes(features, motions, yaws)
        patch = self._patch_features(features[1], pixels.clamp(-1.2, 1.2), axes)
        return self._success(patch, yaws)

    def yaw_inputs(
        self, features: PointerFeatures, motions: Tensor, yaw: Tensor | None = None
    ) -> Tensor:
        """(B, N, 2 | 4): what the success head reads of each motion's yaw: its change
        (sin, cos) and, with ``head_yaw: gripper``, the gripper's final yaw (cos 2y,
        sin 2y): the estimate of its yaw in I_t (or ``yaw`` (B,) radians where finite,
        the teacher in training) turned by the change."""
        change = motions[..., 3:]
        if not self.gripper_yaw:
            return change
        assert features.frame is not None
        estimate = features.frame[:, 11:13].float()
        estimate = estimate / estimate.norm(dim=1, keepdim=True).clamp(min=1e-6)
        if yaw is not None:
            told = doubled(yaw)
            estimate = torch.where(yaw.isfinite()[:, None], told, estimate.detach())
        c, s = estimate[:, None, 0], estimate[:, None, 1]  # (B, 1)
        sin, cos = change[..., 0].float(), change[..., 1].float()  # (B, N)
        cos2, sin2 = cos * cos - sin * sin, 2 * sin * cos
        final = torch.stack([c * cos2 - s * sin2, s * cos2 + c * sin2], -1)
        return torch.cat([change, final.to(change.dtype)], -1)

    def patch_axes(self, features: PointerFeatures, motions: Tensor, yaws: Tensor) -> Tensor | None:
        """With ``patch_frame: gripper``, (B, N, 2, 2): each motion's patch axes for
        :func:`patches`, ``patch_extent`` metres on the table along the fingers' final
        yaw (``yaws``, :meth:`yaw_inputs`) and across it, carried into the image by the
        projective forward model's Jacobian at the motion's end (detached: the patch's
        frame follows the forward model, it does not train it); None otherwise."""
        if not self.gripper_frame:
            return None
        assert features.frame is not None
        qa = features.frame[:, :11].detach().float()
        pixel, depth = self._projected(qa, motions.float())
        # d pixel / d (dx, dy): (A_xy - pixel A_z) / (scale depth), (B, N, 2, 2)
        a = qa[:, None, 2:11].reshape(-1, 1, 3, 3)
        jacobian = (a[..., :2, :2] - pixel[..., None] * a[..., 2:3, :2]) / (
            self.config.motion_scale * depth[..., None]
        )
        final = yaws[..., 2:4].float()
        yaw = torch.atan2(final[..., 1], final[..., 0]) / 2
        c, s = torch.cos(yaw), torch.sin(yaw)
        fingers = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)
        axes = self.config.patch_extent * jacobian @ fingers
        return axes.to(features.images.dtype)

    def dense(self, images: Tensor, pixels: Tensor, axes: Tensor | None = None) -> Tensor:
        """images: (B, 3|4 (x2), s, s) normalised, the patches' (:class:`PointerFeatures`);
        pixels: (B, K, 2) in [-1, 1]; ``axes`` (B, 1 | K, 2, 2), the patches' frame with
        ``patch_frame: gripper`` -> (B, K): the dense readout of the patches there
        (training, and the tie-break off the image; needs ``dense_readout``)."""
        if axes is not None:
            axes = axes.expand(-1, pixels.shape[1], -1, -1)
        return self._readout(self._patch_features(images, pixels, axes), pixels.shape[1])

    def _patch_features(self, images: Tensor, pixels: Tensor, axes: Tensor | None) -> Tensor:
        """images: (B, C, s, s); pixels: (B, N, 2) -> (B * N, F): the patch layers' output
        for the patches there (``axes``: :meth:`patch_axes`)."""
        out: Tensor = self.patch_layers(patches(images, pixels, self.config.patch_size, axes))
        return out

    def _success(self, patch: Tensor, yaws: Tensor) -> Tensor:
        """The success head on patch features (B * N, F) with each motion's yaw inputs
        (B, N, Y) (:meth:`yaw_inputs`) -> (B, N)."""
        b, n, y = yaws.shape
        out: Tensor = self.success(torch.cat([patch, yaws.reshape(b * n, y)], 1))
        return out.reshape(b, n)

    def _readout(self, patch: Tensor, n: int) -> Tensor:
        """The dense readout on patch features (B * N, F) -> (B, N)."""
        if self.dense_head is None:
            raise ValueError("PointerGraspNet.dense: the config has dense_readout off")
        out: Tensor = self.dense_head(patch)
        return out.reshape(-1, n)

    def success_logits(self, features: PointerFeatures, motions: Tensor) -> Tensor:
        """motions: (B, N, 5) -> the success probability's logits (B, N), at the predicted
        pixels: no tie-break."""
        return self.score(features, motions, self.locate(features, motions))

    def head(self, features: PointerFeatures, motions: Tensor) -> Tensor:
        """motions: (B, N, 5) -> the logits (B, N) commands are ranked by
        (:meth:`handeye.model.predictor.GraspPredictor.score`), at the predicted pixels;
        with ``dense_tiebreak`` w, of the success probability minus w times the dense
        readout there, no longer a probability (:meth:`success_logits` and :meth:`forward`
        give the success probability's logits without it)."""
        pixels = self.locate(features, motions)
        w = self.config.dense_tiebreak
        if not w:
            return self.score(features, motions, pixels)
        where = pixels.clamp(-1.2, 1.2)
        yaws = self.yaw_inputs(features, motions)
        axes = self.patch_axes(features, motions, yaws)
        patch = self._patch_features(features[1], where, axes)
        logits = self._success(patch, yaws)
        # one read of each patch serves both heads, unless a pixel lay off the image,
        # where the success head reads the clamped patch and the readout does not
        same = torch.equal(where, pixels)
        readout = (
            self._readout(patch, motions.shape[1])
            if same
            else self.dense(features[1], pixels, axes)
        )
        p = torch.sigmoid(logits.float()) - w * readout.float()
        return torch.logit(p.clamp(1e-6, 1 - 1e-6)).to(logits.dtype)

    @overload
    def forward(self, images: Tensor, motions: Tensor) -> Tensor: ...

    @overload
    def forward(
        self,
        images: Tensor,
        motions: Tensor,
        teacher: Tensor,
        dense: Tensor | None = None,
        teacher_yaw: Tensor | None = None,
    ) -> PointerOutputs: ...

    def forward(
        self,
        images: Tensor,
        motions: Tensor,
        teacher: Tensor | None = None,
        dense: Tensor | None = None,
        teacher_yaw: Tensor | None = None,
    ) -> Tensor | PointerOutputs:
        """images: (B, 6|8, s, s), motions: (B, 5) -> logits (B,) of the success
        probability (no ``dense_tiebreak``: that acts in :meth:`head` alone).

        With ``teacher`` (B, 2) (training): the success head reads the patch at the
        teacher's pixel where it is finite, at the predicted one elsewhere (the
        prediction detached there), and the result is :class:`PointerOutputs`: the
        logits, the predicted pixel of p_T, with ``dense`` pixels (B, K, 2) their dense
        readout (:meth:`dense`) and with ``head_yaw: gripper`` the yaw estimate; the head
        reads ``teacher_yaw`` (B,) radians where finite, the detached estimate
        elsewhere."""
        features = self.trunk(images)
        v = motions.unsqueeze(1)
        if teacher is None:  # the success probability's logit: no tie-break in it
            return self.success_logits(features, v).squeeze(1)
        pixels = self.locate(features, v)
        forced = torch.where(teacher.isfinite(), teacher, pixels[:, 0].detach())
        logits = self.score(features, v, forced.unsqueeze(1), teacher_yaw).squeeze(1)
        readout = None
        if dense is not None:  # in the frame of the sample's own grasp, where it has one
            axes = None
            if self.gripper_frame:
                axes = self.patch_axes(features, v, self.yaw_inputs(features, v, teacher_yaw))
            readout = self.dense(features[1], dense, axes)
        yaw = None
        if self.gripper_yaw and features.frame is not None:
            yaw = features.frame[:, 11:13]
        return PointerOutputs(logits, pixels, readout, yaw)

    def loss(
        self, batch: Batch, objective: Objective, generator: torch.Generator | None = None
    ) -> Loss:
        """The success cross-entropy of the patches at the predicted pixels, where a
        ``pointer_teacher`` fraction of the samples (drawn with ``generator``) read it at
        p_T's true pixel instead, moved by ``pointer_jitter`` pixels of noise (where the
        pixel is known), and with ``head_yaw: gripper`` with the arm's yaw reading; plus
        ``pointer_weight`` times the forward model's squared pixel error at p_T, with
        dense targets ``dense_weight`` times the dense readout's squared error and with
        ``head_yaw: gripper`` ``yaw_weight`` times the yaw estimate's."""
        x, v, y = batch.images, batch.motions, batch.labels
        jitter = objective.pointer_jitter * 2 / self.config.crop_size  # pixels -> [-1, 1]
        use = torch.rand(len(y), 1, generator=generator).to(x.device) < objective.pointer_teacher
        told = batch.pixels
        if jitter:
            noise = torch.randn(told.shape, generator=generator).to(x.device)
            told = told + jitter * noise
        forced = torch.where(use, told, torch.full_like(batch.pixels, math.nan))
        yaw_forced = None
        if self.gripper_yaw and batch.yaws is not None:
            yaw_forced = torch.where(use[:, 0], batch.yaws, math.nan)
        where, known = None, None
        if batch.dense_pixels.shape[1]:
            known = batch.dense_targets.isfinite() & batch.dense_pixels.isfinite().all(-1)
            where = torch.where(known[..., None], batch.dense_pixels, 0.0)
        out = self(x, v, forced, where, yaw_forced)
        aux: Tensor | float = 0.0
        if out.dense is not None and known is not None:
            aux = objective.dense_weight * masked_mean(
                out.dense.float() - batch.dense_targets, known
            )
        truth = batch.pixels[:, None]
        seen = truth.isfinite().all(-1, keepdim=True)
        aux = aux + objective.pointer_weight * masked_mean(out.pixels.float() - truth, seen)
        if out.yaw is not None and batch.yaws is not None:
            arm = batch.yaws
            aux = aux + objective.yaw_weight * masked_mean(
                out.yaw.float() - doubled(arm), arm.isfinite()[:, None]
            )
        success = success_loss(out.logits, y)
        return Loss(success + aux, success, out.logits)

    def estimate_errors(self, batch: Batch) -> dict[str, Tensor]:
        """Per sample (B,), how far the network's estimates lie from their training labels,
        from one pass of the trunk (validation's metrics of the same names):
        ``pixel_error``, crop pixels from the forward model's pixel of p_T to its label
        (NaN where unknown); with ``head_yaw: gripper`` ``yaw_error``, degrees from the
        estimate of the gripper's yaw in I_t to the arm's reading, a half turn alike."""
        features = self.trunk(batch.images)
        predicted = self.locate(features, batch.motions[:, None])
        pixel = ((predicted[:, 0] - batch.pixels) * self.config.crop_size / 2).norm(dim=1)
        out = {"pixel_error": pixel}
        if self.gripper_yaw and batch.yaws is not None and features.frame is not None:
            frame = features.frame.float()
            estimate = torch.atan2(frame[:, 12], frame[:, 11]) / 2
            off = torch.remainder(estimate - batch.yaws + math.pi / 2, math.pi) - math.pi / 2
            out["yaw_error"] = torch.rad2deg(off.abs())
        return out
