"""Simulated GelSight Mini on the left finger pad: the processed map the paper's policies read.

Output, once per 10 Hz step: 240 x 320 x 3 float32 = (depth, strain_x, strain_y), where depth is
the gel surface indentation in pixels of 0.0634 mm and strain is the displacement of a 7 x 9 marker
grid in pixels, spread to a dense field by normalised bilinear tent weights (as the authors'
GelSightOperation pipeline does). Image x runs along the finger (towards the fingertip), image y
across it.

The model, step by step:
1. Contacts on the pad geom give the normal force F_n and the tangential force F_t on the gel.
2. Depth: an orthographic camera 30 mm behind the gel renders the distance to whatever is in front
   of it (props only), giving the gap between gel and object per pixel. The gel is an elastic
   (Winkler) foundation: it is pressed in by delta where the object is closer than delta, and delta
   is set so that the gel's reaction  K_GEL * pixel_area * sum(max(0, delta - gap))  equals F_n.
   Indentation is smoothed by a pyramid of Gaussian blurs (the elastic spread of a real gel, as
   TACTO / Taxim do) with the contact core pinned, then low-passed by the 1 mm protective cover.
3. Shear: the gel surface under the contact stretches by s = F_t / K_SHEAR (a static side load
   stays visible) plus the relative tangential motion of object and pad integrated while the
   contact sticks. The friction cone caps it: once |s| would exceed mu F_n / K_SHEAR the contact
   slips and the integrated part is released (as when the plug slides in the fingers); s returns
   to zero when contact is lost. The field is s
   weighted by the smoothed contact pressure, spread wider by an elastic kernel.
4. Markers sample the shear field on a 7 x 9 grid (raw displacements available); the dense strain
   map is interpolated back from them.
5. The pad (``GelPad``): gain, zero offset, extra blur, noise, marker-grid phase and wear, so that
   the paper's pad swap between data collection and evaluation can be reproduced.
6. Values are reported in steps of 1/32 px, as a real sensor's processing reports a finite
   resolution; stored losslessly, such maps compress about tenfold.

Force-to-depth scale: K_GEL = 5e8 N/m^3, i.e. 40 N spread over the whole 15.2 x 20.3 mm sensing
area indents 0.26 mm = 4.1 px, and over the plug's 8 mm wide housing side 0.49 mm = 7.8 px; shear K_SHEAR = 4e4 N/m, i.e. 10 N tangential = 0.25 mm = 3.9 px, and a
40 N grasp sticks up to 1.2 mm = 19 px of stretch before it slips.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import mujoco
import numpy as np

from .cameras import make_renderer

HEIGHT, WIDTH = 240, 320
MM_PER_PIXEL = 0.0634
PIXEL = MM_PER_PIXEL / 1000            # m
PIXEL_AREA = PIXEL * PIXEL             # m^2
MARKER_ROWS, MARKER_COLS = 7, 9
K_GEL = 5.0e8                          # N/m^3: pressure per metre of indentation
K_SHEAR = 4.0e4                        # N/m: tangential stiffness of the gel under a contact
CAMERA_BEHIND_GEL = 0.03               # m, gelsight camera to gel surface (assets/panda.xml)
CONTACT_REACH = 0.0008                 # m: surfaces further than this from the gel never press it
MAX_INDENT = 0.002                     # m: the gel is 2 mm thick
QUANTUM = 1.0 / 32.0                   # px: output resolution (2 um of depth), far finer than the
                                       # real sensor's, and what lets recorded maps compress
COVER_SIGMA_PX = 6.0                   # the 1 mm Ecoflex cover's low-pass
PYRAMID = ((1.0, 0.35), (3.0, 0.25), (8.0, 0.15), (20.0, 0.08))  # (sigma in coarse px, weight)


@dataclass(frozen=True)
class GelPad:
    """One gel pad's deviations from the ideal sensor. Depth and strain are in pixels.

    Attributes:
        name: recorded with each episode.
        gain: multiplies indentation and shear (a harder or softer, or worn, gel).
        offset: residual (depth, strain_x, strain_y) left after zeroing on the first frame.
        blur_px: extra Gaussian blur sigma of the optics (0 = none).
        depth_noise, marker_noise: per-frame Gaussian noise std on depth and on marker displacement.
        grid_phase: (x, y) shift of the marker grid in px.
        wear: fractional loss of sensitivity at the worn spot (0 = new pad).
        wear_centre: (x, y) of the worn spot in px; wear_radius its size in px.
    """

    name: str
    gain: float = 1.0
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    blur_px: float = 0.0
    depth_noise: float = 0.04
    marker_noise: float = 0.05
    grid_phase: tuple[float, float] = (0.0, 0.0)
    wear: float = 0.0
    wear_centre: tuple[float, float] = (160.0, 120.0)
    wear_radius: float = 60.0

    def __post_init__(self) -> None:
        for field in ("gain", "blur_px", "depth_noise", "marker_noise", "wear", "wear_radius"):
            value = getattr(self, field)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"GelPad.{field} must be a non-negative number, got {value!r}")
        if self.wear >= 1:
            raise ValueError(f"GelPad.wear must be below 1, got {self.wear!r}")

    def noise_floor(self) -> np.ndarray:
        """Per-channel bound that an untouched pad stays within: offset + 6 sigma of its noise + the
        rounding to the output resolution."""
        sigma = np.array([self.depth_noise, self.marker_noise, self.marker_noise])
        return np.abs(self.offset) + 6 * sigma + QUANTUM / 2


PADS = {
    "train": GelPad("train"),
    # A second pad, as after the paper's pad change: softer and worn near the fingertip, its marker
    # grid printed a few pixels off, a little blurrier and noisier, a different zero.
    "test": GelPad("test", gain=0.82, offset=(0.12, 0.08, -0.06), blur_px=1.5, depth_noise=0.06,
                   marker_noise=0.08, grid_phase=(7.0, -5.0), wear=0.35, wear_centre=(250.0, 110.0),
                   wear_radius=70.0),
}


def make_pad(name: str) -> GelPad:
    try:
        return PADS[name]
    except KeyError:
        raise ValueError(f"unknown gel pad {name!r}; valid pads: {', '.join(PADS)}") from None


def marker_grid(phase: tuple[float, float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Marker centres (x of the 9 columns, y of the 7 rows) in px, evenly spaced with half margins."""
    xs = (np.arange(MARKER_COLS) + 0.5) * WIDTH / MARKER_COLS + phase[0]
    ys = (np.arange(MARKER_ROWS) + 0.5) * HEIGHT / MARKER_ROWS + phase[1]
    return xs, ys


def tent_weights(centres: np.ndarray, size: int) -> np.ndarray:
    """size x len(centres) bilinear tent weights (width = the marker spacing), normalised per pixel."""
    spacing = centres[1] - centres[0]
    pixels = np.arange(size)[:, None] + 0.5
    weights = np.clip(1.0 - np.abs(pixels - centres[None, :]) / spacing, 0.0, None)
    empty = weights.sum(axis=1) == 0  # beyond the outer markers: take the nearest one
    weights[empty, np.abs(pixels[empty] - centres[None, :]).argmin(axis=1)] = 1.0
    return weights / weights.sum(axis=1, keepdims=True)


def lab_preview(tactile: np.ndarray) -> np.ndarray:
    """The authors' LAB preview of a (depth, strain_x, strain_y) map, as uint8 RGB.

    L = clip(100 max(depth, 0) / 10, 0, 100), a = clip(128 strain_x / 30, -128, 127),
    b = clip(128 strain_y / 30, -128, 127), then LAB -> RGB.
    """
    lab = np.empty(tactile.shape, np.float32)
    lab[..., 0] = np.clip(100.0 * np.maximum(tactile[..., 0], 0.0) / 10.0, 0.0, 100.0)
    lab[..., 1] = np.clip(128.0 * tactile[..., 1] / 30.0, -128.0, 127.0)
    lab[..., 2] = np.clip(128.0 * tactile[..., 2] / 30.0, -128.0, 127.0)
    rgb = cv2.cvtColor(lab, cv2.COLOR_Lab2RGB)
    return (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


class GelSight:
    """The sensor on one finger pad of one model. ``reset`` per episode, ``update`` per 10 Hz step."""

    def __init__(self, model: mujoco.MjModel, pad_geom: str = "left_pad", camera: str = "gelsight",
                 friction: float | None = None) -> None:
        self.model = model
        self.pad_geom = model.geom(pad_geom).id
        self.pad_body = model.geom_bodyid[self.pad_geom]
        self.camera = model.camera(camera).id
        self.friction = float(model.geom_friction[self.pad_geom, 0]) if friction is None else friction
        self._renderer: mujoco.Renderer | None = None
        self._scene_option = mujoco.MjvOption()
        self._scene_option.geomgroup[:] = 0
        self._scene_option.geomgroup[0] = 1  # props only: the finger, hand and arm are not in front of the gel
        self._force = np.zeros(6)
        self.reset(PADS["train"], seed=0)

    def reset(self, pad: GelPad, seed: int) -> None:
        self.pad, self.seed = pad, int(seed)
        self.shear_stick = np.zeros(2)   # m, relative motion integrated while sticking
        self.shear = np.zeros(2)         # m, current gel surface stretch (sensor x, y)
        self._last_contact: tuple[int, np.ndarray] | None = None  # body, contact point in pad frame
        xs, ys = marker_grid(pad.grid_phase)
        self.marker_xs, self.marker_ys = xs, ys
        self._wx, self._wy = tent_weights(xs, WIDTH), tent_weights(ys, HEIGHT)
        u, v = np.meshgrid(np.arange(WIDTH) + 0.5, np.arange(HEIGHT) + 0.5)
        d2 = (u - pad.wear_centre[0]) ** 2 + (v - pad.wear_centre[1]) ** 2
        sensitivity = 1.0 - pad.wear * np.exp(-d2 / (2 * pad.wear_radius ** 2))
        self._gain = (pad.gain * sensitivity).astype(np.float32)
        cols = np.clip(xs.astype(int), 0, WIDTH - 1)
        rows = np.clip(ys.astype(int), 0, HEIGHT - 1)
        self._grid = np.ix_(rows, cols)
        self._coarse_grid = np.ix_(rows // 4, cols // 4)
        self._marker_shape = (MARKER_ROWS, MARKER_COLS, 2)
        self.markers = np.zeros((MARKER_ROWS, MARKER_COLS, 2), np.float32)
        self.normal_force = 0.0
        self.tangential_force = np.zeros(2)

    # --- one frame -----------------------------------------------------------------------------

    def update(self, data: mujoco.MjData) -> np.ndarray:
        """The (depth, strain_x, strain_y) map for the current state, advancing the shear state."""
        self._time = data.time
        normal, tangential, body, point = self._pad_contacts(data)
        self.normal_force, self.tangential_force = normal, tangential
        self._advance_shear(data, normal, tangential, body, point)
        indent = self._indentation(data, normal) if normal > 0 else None
        if indent is None:
            return self._measure(np.zeros((HEIGHT, WIDTH), np.float32), np.zeros(self._marker_shape, np.float32))
        # shear lives where the gel is pressed, spread by the gel's elasticity; only the markers see it
        coarse = cv2.resize(indent, (WIDTH // 4, HEIGHT // 4), interpolation=cv2.INTER_AREA)
        spread = cv2.GaussianBlur(coarse / max(float(coarse.max()), 1e-12), (0, 0), 3.0)
        at_markers = spread[self._coarse_grid]
        shear_px = self.shear / PIXEL
        return self._measure(indent / PIXEL, at_markers[..., None] * shear_px.astype(np.float32))

    def _pad_contacts(self, data: mujoco.MjData):
        """Total normal force (N), tangential force on the gel in sensor (x, y) (N), the body pressing
        hardest and its contact point in the pad's frame."""
        m = self.model
        pad_rot = data.xmat[self.pad_body].reshape(3, 3)
        # sensor axes in the pad body's frame: image x along the finger (+z), image y across (-x)
        total = np.zeros(3)
        strongest, best, point = -1, 0.0, None
        for i in range(data.ncon):
            contact = data.contact[i]
            if contact.geom1 == self.pad_geom:
                sign, other = -1.0, contact.geom2  # mj_contactForce is the force on geom2
            elif contact.geom2 == self.pad_geom:
                sign, other = 1.0, contact.geom1
            else:
                continue
            if contact.efc_address < 0:
                continue
            mujoco.mj_contactForce(m, data, i, self._force)
            frame = contact.frame.reshape(3, 3)  # rows: normal, tangent 1, tangent 2 (world)
            force_world = sign * (frame.T @ self._force[:3])
            local = pad_rot.T @ force_world  # on the pad, in the pad frame (its y is the gel normal)
            total += local
            if local[1] > best:
                best = local[1]
                strongest = int(m.geom_bodyid[other])
                point = pad_rot.T @ (contact.pos - data.xpos[self.pad_body])
        normal = max(0.0, total[1])  # the gel faces the pad's -y: pressing on it pushes along +y
        # friction on the gel drags its surface: sensor x = pad +z, sensor y = pad -x
        tangential = np.array([total[2], -total[0]])
        return normal, tangential, strongest, point

    def _indentation(self, data: mujoco.MjData, normal: float) -> np.ndarray | None:
        """Gel indentation (m), 240 x 320, for a total normal force ``normal`` (N); None if nothing
        in view is close enough to the gel to press it."""
        gap = self._render_depth(data) - CAMERA_BEHIND_GEL
        # solve K_GEL * PIXEL_AREA * sum(max(0, delta - gap)) = normal on a 4x coarser map
        coarse = cv2.resize(gap, (WIDTH // 4, HEIGHT // 4), interpolation=cv2.INTER_AREA)
        candidates = np.sort(coarse[coarse < CONTACT_REACH].ravel())
        if candidates.size == 0:  # the contact is on the pad's rim, outside the sensing area
            return None
        area = PIXEL_AREA * 16.0
        volume = normal / (K_GEL * area)  # sum of (delta - gap) over pressed coarse pixels
        k = np.arange(1, candidates.size + 1)
        # with the k closest pixels pressed, delta = (volume + sum of their gaps) / k; take the k
        # whose delta stays below the next pixel's gap
        delta_k = (volume + np.cumsum(candidates)) / k
        fits = np.append(delta_k[:-1] <= candidates[1:], True)
        delta = min(float(delta_k[np.argmax(fits)]), float(candidates[0]) + MAX_INDENT)
        core = np.clip(delta - gap, 0.0, MAX_INDENT).astype(np.float32)
        return self._spread(core)

    def _spread(self, core: np.ndarray) -> np.ndarray:
        """Elastic spreading (Gaussian pyramid on a coarse map) with the core pinned, then the cover."""
        small = cv2.resize(core, (WIDTH // 4, HEIGHT // 4), interpolation=cv2.INTER_AREA)
        smooth = sum(w * cv2.GaussianBlur(small, (0, 0), s) for s, w in PYRAMID)
        smooth = cv2.resize(smooth, (WIDTH, HEIGHT), interpolation=cv2.INTER_LINEAR)
        gel = np.maximum(core, smooth)
        return cv2.GaussianBlur(gel, (0, 0), COVER_SIGMA_PX)

    def _advance_shear(self, data, normal, tangential, body, point) -> None:
        if normal <= 0 or body < 0:
            self.shear_stick[:] = 0.0
            self.shear[:] = 0.0
            self._last_contact = None
            return
        if self._last_contact is not None and self._last_contact[0] == body:
            self.shear_stick += self._relative_motion(data, body, *self._last_contact[1:])
        cap = self.friction * normal / K_SHEAR
        load = tangential / K_SHEAR
        total = load + self.shear_stick
        if np.linalg.norm(total) > cap:  # slip: the stuck patch lets go, only the load stretches the gel
            self.shear_stick[:] = 0.0
            total = load * min(1.0, cap / max(float(np.linalg.norm(load)), 1e-12))
        self.shear = total
        self._last_contact = (body, point, self._poses(data, body))

    def _poses(self, data, body):
        return (data.xpos[body].copy(), data.xmat[body].reshape(3, 3).copy(),
                data.xpos[self.pad_body].copy(), data.xmat[self.pad_body].reshape(3, 3).copy())

    def _relative_motion(self, data, body, point, poses) -> np.ndarray:
        """How far the material point of ``body`` that touched the gel last frame moved along the
        gel since then, in sensor (x, y) metres."""
        body_pos, body_rot, pad_pos, pad_rot = poses
        world = pad_pos + pad_rot @ point                    # last frame's contact point
        on_body = body_rot.T @ (world - body_pos)            # as a point of the object
        now_world = data.xpos[body] + data.xmat[body].reshape(3, 3) @ on_body
        now_pad = data.xmat[self.pad_body].reshape(3, 3).T @ (now_world - data.xpos[self.pad_body])
        moved = now_pad - point
        return np.array([moved[2], -moved[0]])

    def _measure(self, depth_px: np.ndarray, shear_at_markers: np.ndarray) -> np.ndarray:
        """What the pad reports: gain and wear, blur, noise and zero offset on the depth; markers
        displaced by the shear (7 x 9 x 2 px) with noise, spread back to a dense map."""
        pad = self.pad
        # noise is a function of (episode seed, simulated time) alone, so that any process that
        # mirrors the same states (a ROS sensor node, say) reports the same frames
        rng = np.random.default_rng((self.seed, int(round(self._time * 1000))))
        depth = depth_px * self._gain
        if pad.blur_px > 0:
            depth = cv2.GaussianBlur(depth, (0, 0), pad.blur_px)
        depth += pad.depth_noise * rng.standard_normal(depth.shape, dtype=np.float32)
        markers = shear_at_markers * self._gain[self._grid][..., None]
        markers += pad.marker_noise * rng.standard_normal(markers.shape, dtype=np.float32)
        self.markers = markers
        out = np.empty((HEIGHT, WIDTH, 3), np.float32)
        out[..., 0] = depth + pad.offset[0]
        out[..., 1] = self._wy @ markers[..., 0] @ self._wx.T + pad.offset[1]
        out[..., 2] = self._wy @ markers[..., 1] @ self._wx.T + pad.offset[2]
        return np.round(out * (1.0 / QUANTUM)) * np.float32(QUANTUM)

    def _render_depth(self, data: mujoco.MjData) -> np.ndarray:
        """Distance (m) from the gelsight camera's image plane to the first prop, 240 x 320."""
        if self._renderer is None:
            self._renderer = make_renderer(self.model, HEIGHT, WIDTH)
            self._renderer.enable_depth_rendering()
        self._renderer.update_scene(data, camera=self.camera, scene_option=self._scene_option)
        # mujoco.Renderer linearises depth for a perspective camera; this one is orthographic, so
        # undo that to the reversed-Z buffer value w and map it linearly: d = far - w (far - near)
        near, far, c_coef, d_coef = self._depth_coefficients
        w = d_coef / self._renderer.render().astype(np.float64) - c_coef
        return (far - w * (far - near)).astype(np.float32)

    @property
    def _depth_coefficients(self) -> tuple[float, float, float, float]:
        extent = self.model.stat.extent
        near = np.float32(self.model.vis.map.znear * extent)
        far = np.float32(self.model.vis.map.zfar * extent)
        c_coef = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d_coef = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        return float(near), float(far), float(c_coef), float(d_coef)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
