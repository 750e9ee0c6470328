"""Image formation of the studio: a textured room, a floor in perspective and a shaded person.

Per camera the static scene (floor at z = 0, walls, clutter boxes, the other cameras' tripods)
is ray cast once through the camera's distortion model into a linear-radiance background.  Per
frame the posed body and the simulated garment are projected, rasterized with a z-buffer
(:func:`clothmocap_core.raster.rasterize`, front-most triangle per pixel) and shaded per pixel
(Gouraud-interpolated normals, Lambert key + fill light + ambient, procedural cloth patterns,
the inner side of the garment darker); a soft contact shadow darkens the floor; then the camera
applies its exposure gain, white balance and vignetting, optical blur, gamma and sensor noise.
The ground-truth mask is the union of the person's triangles (body and garment).
"""

import math

import cv2
import numba
import numpy as np

from clothmocap_core.raster import rasterize

# Materials (per triangle).
SKIN, SHOE, TOP, GARMENT, LEGWEAR = range(5)

KEY_LIGHT = np.array([0.35, -0.45, 0.82])
FILL_LIGHT = np.array([-0.6, 0.5, 0.35])


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def srgb_lut(n=4096):
    """Return a uint8 lookup table from linear radiance (``n`` steps over 0..1) to sRGB-ish."""
    x = np.linspace(0.0, 1.0, n)
    return np.clip(255.0 * x ** (1 / 2.2) + 0.5, 0, 255).astype(np.uint8)


LUT = srgb_lut()


# ---------------------------------------------------------------------------------------------
# procedural textures (numpy, used for the static background)

def _value_noise(P, rng, octaves=4, base=2.0):
    """Return smooth pseudo-noise in [-1, 1] of 3D points ``P (n, 3)`` (sum of random waves)."""
    out = np.zeros(len(P))
    amp = 1.0
    total = 0.0
    for o in range(octaves):
        f = base * (2.0 ** o)
        for _ in range(3):
            d = _unit(rng.normal(size=3))
            out += amp * np.sin(f * (P @ d) * 2 * np.pi + rng.uniform(0, 2 * np.pi))
            total += amp
        amp *= 0.55
    return out / total * 1.7


class Scene:
    """The static studio around the capture volume (seeded).

    Attributes
    ----------
    half_x, half_y, height : float
        Room extents around the volume centre, metres.
    boxes : list of (lo (3,), hi (3,), colour (3,), pattern int)
        Clutter (cabinets, crates, tables).
    poles : list of (x, y, radius, top)
        Tripods of the cameras.
    """

    def __init__(self, rig, seed=0, centre=(0.0, 0.0)):
        rng = np.random.default_rng(seed + 31337)
        self.rng_seed = seed
        self.centre = np.array(centre, dtype=np.float64)
        cams = np.array([c.center for c in rig.cameras])
        reach = max(np.abs(cams[:, 0] - centre[0]).max(), np.abs(cams[:, 1] - centre[1]).max())
        self.half_x = reach + rng.uniform(1.2, 2.5)
        self.half_y = reach + rng.uniform(1.2, 2.5)
        self.height = rng.uniform(2.8, 3.4)
        self.floor_kind = int(rng.integers(0, 3))  # planks, tiles, speckled vinyl
        self.floor_colour = rng.uniform(0.25, 0.55) * _unit(rng.uniform(0.8, 1.0, 3)) * 1.5
        self.wall_colour = rng.uniform(0.45, 0.75) * _unit(rng.uniform(0.85, 1.0, 3)) * 1.6
        self.boxes = []
        for _ in range(int(rng.integers(10, 16))):
            # along the walls, outside the capture volume
            side = rng.integers(0, 4)
            w, d, h = rng.uniform(0.3, 1.4), rng.uniform(0.3, 0.8), rng.uniform(0.3, 2.0)
            if side < 2:
                x = (1 if side == 0 else -1) * (self.half_x - d / 2 - rng.uniform(0, 0.4))
                y = rng.uniform(-self.half_y + 0.5, self.half_y - 0.5)
                lo, hi = np.array([x - d / 2, y - w / 2, 0]), np.array([x + d / 2, y + w / 2, h])
            else:
                y = (1 if side == 2 else -1) * (self.half_y - d / 2 - rng.uniform(0, 0.4))
                x = rng.uniform(-self.half_x + 0.5, self.half_x - 0.5)
                lo, hi = np.array([x - w / 2, y - d / 2, 0]), np.array([x + w / 2, y + d / 2, h])
            lo[:2] += centre
            hi[:2] += centre
            col = rng.uniform(0.1, 0.8, 3) * rng.uniform(0.5, 1.0)
            self.boxes.append((lo, hi, col, int(rng.integers(0, 3))))
        # a few posters on the walls: (wall index, centre along wall, z, w, h, colour, colour2)
        self.posters = [(int(rng.integers(0, 4)), rng.uniform(-2.5, 2.5), rng.uniform(1.0, 2.2),
                         rng.uniform(0.4, 1.2), rng.uniform(0.4, 1.0), rng.uniform(0.05, 0.9, 3),
                         rng.uniform(0.05, 0.9, 3)) for _ in range(int(rng.integers(6, 12)))]
        self.poles = [(c[0], c[1], 0.025, c[2] - 0.05) for c in cams]
        self.noise_seed = int(rng.integers(0, 2 ** 31))

    def cast(self, origin, dirs):
        """Ray cast the static scene.

        Parameters
        ----------
        origin : (3,) float
        dirs : (n, 3) float
            Unit ray directions.

        Returns
        -------
        radiance : (n, 3) float32
            Linear radiance of the first hit.
        floor_xy : (n, 2) float64
            World xy of the hit where the first hit is the floor, NaN elsewhere.
        """
        n = len(dirs)
        o = np.asarray(origin, dtype=np.float64)
        t_best = np.full(n, np.inf)
        kind = np.full(n, -1)  # 0 floor, 1 wall/ceiling, 2 box, 3 pole
        idx = np.zeros(n, dtype=np.int64)
        with np.errstate(divide='ignore', invalid='ignore'):
            # floor
            t = np.where(dirs[:, 2] < -1e-9, -o[2] / dirs[:, 2], np.inf)
            upd = t < t_best
            t_best[upd], kind[upd] = t[upd], 0
            # room walls and ceiling (inside of a box): exit distance
            lo = np.array([self.centre[0] - self.half_x, self.centre[1] - self.half_y, -1.0])
            hi = np.array([self.centre[0] + self.half_x, self.centre[1] + self.half_y,
                           self.height])
            t1 = (lo - o) / dirs
            t2 = (hi - o) / dirs
            t_exit = np.nanmin(np.where(dirs != 0, np.maximum(t1, t2), np.inf), axis=1)
            upd = t_exit < t_best
            t_best[upd], kind[upd] = t_exit[upd], 1
            for b, (blo, bhi, _, _) in enumerate(self.boxes):
                t1 = (blo - o) / dirs
                t2 = (bhi - o) / dirs
                tn = np.max(np.minimum(t1, t2), axis=1)
                tf = np.min(np.maximum(t1, t2), axis=1)
                hit = (tn <= tf) & (tn > 0) & (tn < t_best)
                t_best[hit], kind[hit], idx[hit] = tn[hit], 2, b
            for p, (px, py, r, top) in enumerate(self.poles):
                dx, dy = o[0] - px, o[1] - py
                a = dirs[:, 0] ** 2 + dirs[:, 1] ** 2
                bq = 2 * (dx * dirs[:, 0] + dy * dirs[:, 1])
                cq = dx * dx + dy * dy - r * r
                disc = bq * bq - 4 * a * cq
                tp = (-bq - np.sqrt(np.maximum(disc, 0))) / (2 * a)
                z = o[2] + tp * dirs[:, 2]
                hit = (disc > 0) & (tp > 0.05) & (z < top) & (z > 0) & (tp < t_best)
                t_best[hit], kind[hit], idx[hit] = tp[hit], 3, p
        P = o + dirs * np.where(np.isfinite(t_best), t_best, 0.0)[:, None]
        rng = np.random.default_rng(self.noise_seed)
        rad = np.zeros((n, 3))
        # floor
        f = kind == 0
        Pf = P[f]
        nz = _value_noise(Pf, rng, octaves=5, base=1.5)
        fine = _value_noise(Pf * 9.0, rng, octaves=2, base=3.0)
        base = np.tile(self.floor_colour, (len(Pf), 1))
        if self.floor_kind == 0:  # planks along x
            plank = np.floor((Pf[:, 1] - self.centre[1]) / 0.14)
            shift = np.sin(plank * 12.9898) * 43758.5453 % 1.0
            seam = np.abs(((Pf[:, 1] - self.centre[1]) / 0.14) % 1.0 - 0.5) > 0.47
            endj = np.abs(((Pf[:, 0] + shift * 1.7) / 1.2) % 1.0 - 0.5) > 0.495
            tone = 0.8 + 0.35 * (np.sin(plank * 78.233) * 12345.678 % 1.0)
            grain = 1 + 0.12 * np.sin(Pf[:, 0] * 40 + 3 * nz)
            base = base * (tone * grain)[:, None] * np.where(seam | endj, 0.45, 1.0)[:, None]
        elif self.floor_kind == 1:  # tiles
            u, v = (Pf[:, 0] / 0.5) % 1.0, (Pf[:, 1] / 0.5) % 1.0
            grout = (np.minimum(u, 1 - u) < 0.02) | (np.minimum(v, 1 - v) < 0.02)
            chk = (np.floor(Pf[:, 0] / 0.5) + np.floor(Pf[:, 1] / 0.5)) % 2
            base = base * (0.85 + 0.25 * chk)[:, None] * np.where(grout, 0.55, 1.0)[:, None]
        base = base * (1 + 0.15 * nz + 0.08 * fine)[:, None]
        # soft light pool around the volume centre
        r2 = np.sum((Pf[:, :2] - self.centre) ** 2, axis=1)
        rad[f] = base * (0.55 + 0.6 * np.exp(-r2 / 18.0))[:, None]
        # walls / ceiling
        w = kind == 1
        Pw = P[w]
        nz = _value_noise(Pw, rng, octaves=5, base=0.8)
        col = np.tile(self.wall_colour, (len(Pw), 1)) * (1 + 0.1 * nz)[:, None]
        ceil = Pw[:, 2] > self.height - 1e-6
        col[ceil] *= 0.55
        # skirting board and a horizontal stripe
        col[Pw[:, 2] < 0.12] *= 0.35
        stripe = (Pw[:, 2] > 1.1) & (Pw[:, 2] < 1.18)
        col[stripe] = col[stripe] * np.array([0.6, 0.7, 0.9])
        for wall, c, z, pw, ph, c1, c2 in self.posters:
            along = Pw[:, 1] - self.centre[1] if wall < 2 else Pw[:, 0] - self.centre[0]
            on_wall = (np.abs(Pw[:, 0] - self.centre[0] - (self.half_x if wall == 0 else
                                                          -self.half_x)) < 1e-3) if wall < 2 \
                else (np.abs(Pw[:, 1] - self.centre[1] - (self.half_y if wall == 2 else
                                                         -self.half_y)) < 1e-3)
            inside = on_wall & (np.abs(along - c) < pw / 2) & (np.abs(Pw[:, 2] - z) < ph / 2)
            pat = np.sin((along[inside] - c) * 25) * np.sin((Pw[inside, 2] - z) * 17) > 0
            col[inside] = np.where(pat[:, None], c1, c2)
        rad[w] = col * (0.75 + 0.15 * np.clip(Pw[:, 2] / self.height, 0, 1))[:, None]
        # boxes
        for b, (blo, bhi, bcol, pat) in enumerate(self.boxes):
            sel = (kind == 2) & (idx == b)
            if not np.any(sel):
                continue
            Pb = P[sel]
            nz = _value_noise(Pb * 3, rng, octaves=3)
            shade = np.ones(len(Pb))
            top = np.abs(Pb[:, 2] - bhi[2]) < 1e-4
            shade[top] = 1.25
            side = np.minimum(np.abs(Pb[:, 0] - blo[0]), np.abs(Pb[:, 0] - bhi[0])) < 1e-4
            shade[side] *= 0.75
            if pat == 1:  # shelves / drawers
                shade *= np.where(((Pb[:, 2] - blo[2]) / 0.35) % 1.0 < 0.06, 0.4, 1.0)
            elif pat == 2:  # printed labels
                shade *= 1 + 0.5 * (np.sin(Pb[:, 0] * 31) * np.sin(Pb[:, 1] * 29)
                                    * np.sin(Pb[:, 2] * 23) > 0.3)
            rad[sel] = bcol * (shade * (1 + 0.2 * nz))[:, None]
        # tripods
        rad[kind == 3] = np.array([0.05, 0.05, 0.055])
        floor_xy = np.full((n, 2), np.nan)
        floor_xy[f] = Pf[:, :2]
        return rad.astype(np.float32), floor_xy


class CameraView:
    """Per-camera static data: background radiance, floor coordinates, gain map, noise bank."""

    def __init__(self, camera, scene, seed, exposure=1.0, noise_sigma=2.5, shadow_scale=8):
        self.camera = camera
        W, H = camera.width, camera.height
        rng = np.random.default_rng(seed)
        u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        uv = np.stack([u.ravel(), v.ravel()], axis=1)
        n, _ = camera.pluecker_lines(uv)
        rad, floor_xy = scene.cast(camera.center, n)
        self.background = rad.reshape(H, W, 3)
        s = shadow_scale
        self.floor_xy_small = floor_xy.reshape(H, W, 2)[s // 2::s, s // 2::s].copy()
        # exposure gain x white balance x vignetting (cos^4 of the field angle)
        xy = camera.normalized(uv)
        cos4 = (1.0 / (1.0 + np.sum(xy ** 2, axis=1))) ** 2
        wb = 1.0 + rng.normal(0, 0.04, 3)
        self.gain = (exposure * cos4.reshape(H, W, 1) * wb).astype(np.float32)
        self.noise_bank = np.clip(rng.normal(0, noise_sigma, (3, H, W, 3)), -127, 127) \
            .astype(np.int8)
        self.rng = np.random.default_rng(seed + 1)

    def shadow(self, feet_xy, pelvis_xy, strength=0.5):
        """Return the (H, W) float32 floor darkening factor of a contact shadow."""
        F = self.floor_xy_small
        fac = np.ones(F.shape[:2], dtype=np.float32)
        ok = ~np.isnan(F[..., 0])
        if not np.any(ok):
            return None
        acc = np.zeros(F.shape[:2])
        for p, s, a in [(q, 0.09, 1.0) for q in feet_xy] + [(pelvis_xy, 0.35, 0.45)]:
            d2 = (F[..., 0] - p[0]) ** 2 + (F[..., 1] - p[1]) ** 2
            acc += a * np.exp(-0.5 * np.nan_to_num(d2, nan=1e6) / (s * s))
        fac[ok] = 1.0 - strength * np.clip(acc[ok], 0, 1)
        H, W = self.background.shape[:2]
        return cv2.resize(fac, (W, H), interpolation=cv2.INTER_LINEAR)


@numba.njit(cache=True, nogil=True)
def _shade_composite(ids, uv, faces, normals, albedo, tuv, tri_mat, backface, bg, shadow,
                     has_shadow, key, fill, ambient, pattern, pcol, out):
    H, W = ids.shape
    for y in range(H):
        for x in range(W):
            t = ids[y, x]
            if t < 0:
                s = shadow[y, x] if has_shadow else 1.0
                for c in range(3):
                    out[y, x, c] = bg[y, x, c] * s
                continue
            a, b, cc = faces[t, 0], faces[t, 1], faces[t, 2]
            x0, y0 = uv[a, 0], uv[a, 1]
            x1, y1 = uv[b, 0], uv[b, 1]
            x2, y2 = uv[cc, 0], uv[cc, 1]
            den = (y1 - y2) * (x0 - x2) + (x2 - x1) * (y0 - y2)
            if den == 0.0:
                w0, w1 = 1.0 / 3, 1.0 / 3
            else:
                w0 = ((y1 - y2) * (x - x2) + (x2 - x1) * (y - y2)) / den
                w1 = ((y2 - y0) * (x - x2) + (x0 - x2) * (y - y2)) / den
            w2 = 1.0 - w0 - w1
            nx = w0 * normals[a, 0] + w1 * normals[b, 0] + w2 * normals[cc, 0]
            ny = w0 * normals[a, 1] + w1 * normals[b, 1] + w2 * normals[cc, 1]
            nz = w0 * normals[a, 2] + w1 * normals[b, 2] + w2 * normals[cc, 2]
            nn = math.sqrt(nx * nx + ny * ny + nz * nz) + 1e-12
            nx, ny, nz = nx / nn, ny / nn, nz / nn
            dim = 1.0
            if backface[t]:
                nx, ny, nz = -nx, -ny, -nz
                dim = 0.6
            lk = max(nx * key[0] + ny * key[1] + nz * key[2], 0.0)
            lf = max(nx * fill[0] + ny * fill[1] + nz * fill[2], 0.0)
            light = (ambient + 0.75 * lk + 0.3 * lf) * dim
            m = tri_mat[t]
            f = 1.0
            pt = pattern[m]
            u = w0 * tuv[a, 0] + w1 * tuv[b, 0] + w2 * tuv[cc, 0]
            v = w0 * tuv[a, 1] + w1 * tuv[b, 1] + w2 * tuv[cc, 1]
            use2 = False
            if pt == 1:  # stripes along the garment
                use2 = math.sin(u * 2 * math.pi / 0.06) > 0.3
            elif pt == 2:  # plaid
                su = math.sin(u * 2 * math.pi / 0.09)
                sv = math.sin(v * 2 * math.pi / 0.09)
                use2 = (su > 0.5) != (sv > 0.5)
                f = 0.85 + 0.15 * (su * sv)
            elif pt == 3:  # denim-like twill
                f = 0.85 + 0.15 * math.sin((u + v) * 2 * math.pi / 0.004) \
                    * math.sin(v * 2 * math.pi / 0.05)
            elif pt == 4:  # dots
                su = math.sin(u * 2 * math.pi / 0.05)
                sv = math.sin(v * 2 * math.pi / 0.05)
                use2 = su * sv > 0.55
            for c in range(3):
                alb = w0 * albedo[a, c] + w1 * albedo[b, c] + w2 * albedo[cc, c]
                if use2:
                    alb = pcol[m, c]
                out[y, x, c] = alb * f * light


@numba.njit(cache=True, nogil=True)
def _finish(lin, gain, lut, noise, oy, ox, out):
    H, W, _ = lin.shape
    n = lut.shape[0] - 1
    for y in range(H):
        yy = (y + oy) % H
        for x in range(W):
            xx = (x + ox) % W
            for c in range(3):
                v = lin[y, x, c] * gain[y, x, c]
                i = int(v * n + 0.5)
                if i > n:
                    i = n
                elif i < 0:
                    i = 0
                q = int(lut[i]) + int(noise[yy, xx, c])
                if q < 0:
                    q = 0
                elif q > 255:
                    q = 255
                out[y, x, c] = q


def vertex_normals(V, F):
    """Return area-weighted unit vertex normals, (n, 3) float64."""
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N = np.zeros_like(V)
    for k in range(3):
        for c in range(3):
            N[:, c] += np.bincount(F[:, k], weights=fn[:, c], minlength=len(V))
    return N / (np.linalg.norm(N, axis=1, keepdims=True) + 1e-12)


class PersonLook:
    """Static appearance of the person: per-vertex albedo, texture uv, per-triangle materials.

    Parameters
    ----------
    n_vertices : int
    faces : (m, 3) int
    vertex_material : (n,) int
    tex_uv : (n, 2) float
        Garment texture coordinates (metres along / around the cloth), zero elsewhere.
    seed : int
    """

    PALETTE_GARMENT = np.array([
        [0.55, 0.05, 0.07], [0.05, 0.12, 0.45], [0.10, 0.30, 0.12], [0.45, 0.30, 0.05],
        [0.25, 0.05, 0.35], [0.60, 0.25, 0.05], [0.06, 0.20, 0.35], [0.35, 0.35, 0.38]])
    PALETTE_TOP = np.array([
        [0.7, 0.7, 0.68], [0.08, 0.08, 0.1], [0.5, 0.08, 0.1], [0.15, 0.3, 0.5],
        [0.45, 0.45, 0.2]])

    def __init__(self, faces, vertex_material, tex_uv, seed, garment_type='skirt'):
        rng = np.random.default_rng(seed + 4242)
        skin = np.array([0.62, 0.42, 0.32]) * rng.uniform(0.55, 1.15)
        skin = np.clip(skin * (1 + rng.normal(0, 0.05, 3)), 0.03, 0.95)
        shoe = rng.uniform(0.02, 0.2) * np.array([1.0, 0.95, 0.9])
        if rng.uniform() < 0.3:
            shoe = np.array([0.8, 0.8, 0.8])
        top = self.PALETTE_TOP[rng.integers(len(self.PALETTE_TOP))]
        g = self.PALETTE_GARMENT[rng.integers(len(self.PALETTE_GARMENT))]
        g = np.clip(g * rng.uniform(0.8, 1.25), 0.02, 0.9)
        legwear = np.array([0.05, 0.05, 0.06]) if rng.uniform() < 0.25 else skin
        mats = np.array([skin, shoe, top, g, legwear])
        self.pattern = np.zeros(5, dtype=np.int64)
        if garment_type == 'shorts':
            self.pattern[GARMENT] = 3 if rng.uniform() < 0.6 else int(rng.choice([0, 1]))
        else:
            self.pattern[GARMENT] = int(rng.choice([0, 1, 2, 2, 4]))
        self.pcol = mats.copy()
        self.pcol[GARMENT] = np.clip(g * rng.uniform(0.35, 0.6) + rng.uniform(0, 0.25, 3),
                                     0.02, 0.9)
        vm = np.asarray(vertex_material)
        self.albedo = mats[vm].astype(np.float64)
        self.albedo *= (1 + rng.normal(0, 0.02, (len(vm), 1)))
        F = np.asarray(faces)
        # a triangle takes the majority material of its vertices
        m3 = vm[F]
        self.tri_mat = np.where(m3[:, 1] == m3[:, 2], m3[:, 1], m3[:, 0]).astype(np.int64)
        self.faces = np.ascontiguousarray(F, dtype=np.int64)
        self.tex_uv = np.ascontiguousarray(tex_uv, dtype=np.float64)


def render_view(view, look, X, normals, feet_xy, pelvis_xy, lin=None):
    """Render one camera image of the posed person.

    Parameters
    ----------
    view : CameraView
    look : PersonLook
    X : (n, 3) float64
        World positions of the person's vertices (body then garment).
    normals : (n, 3) float64
        Unit vertex normals (outward).
    feet_xy : list of (2,) float
        Foot positions for the contact shadow.
    pelvis_xy : (2,) float

    Returns
    -------
    image : (H, W, 3) uint8
        RGB.
    mask : (H, W) uint8
        255 on the person (body and garment).
    """
    cam = view.camera
    W, H = cam.width, cam.height
    uv, depth = cam.project(X)
    mask, _, ids = rasterize(uv, depth, look.faces, W, H, zbuffer=True)
    F = look.faces
    area = (uv[F[:, 1], 0] - uv[F[:, 0], 0]) * (uv[F[:, 2], 1] - uv[F[:, 0], 1]) \
        - (uv[F[:, 2], 0] - uv[F[:, 0], 0]) * (uv[F[:, 1], 1] - uv[F[:, 0], 1])
    # in pixel coordinates (y down) an outward, camera-facing triangle has negative area
    backface = area > 0
    shadow = view.shadow(feet_xy, pelvis_xy)
    if lin is None:
        lin = np.empty((H, W, 3), dtype=np.float32)
    _shade_composite(ids, uv, F, normals, look.albedo, look.tex_uv, look.tri_mat, backface,
                     view.background, shadow if shadow is not None else
                     np.ones((1, 1), np.float32), shadow is not None,
                     _unit(KEY_LIGHT), _unit(FILL_LIGHT), 0.32, look.pattern, look.pcol, lin)
    lin = cv2.GaussianBlur(lin, (3, 3), 0.6)
    out = np.empty((H, W, 3), dtype=np.uint8)
    k = int(view.rng.integers(0, len(view.noise_bank)))
    _finish(lin, view.gain, LUT, view.noise_bank[k], int(view.rng.integers(0, H)),
            int(view.rng.integers(0, W)), out)
    return out, mask
