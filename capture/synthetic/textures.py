"""Procedural textures: seeded images (table, walls, floor, ChArUco board) and 3D value noise.

Image textures are sampled with mip-mapping (trilinear between pyramid levels
chosen by the pixel footprint) so that fine, feature-rich patterns do not alias.
"""

from __future__ import annotations

import numpy as np


def _noise_image(rng: np.random.Generator, h: int, w: int, octaves: int = 5, base: int = 4) -> np.ndarray:
    """Fractal value noise in [0, 1], float32 [h, w]."""
    import cv2

    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        n = base * 2**o
        grid = rng.random((n + 1, n + 1)).astype(np.float32)
        out += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.55
    out /= total
    return np.clip((out - out.min()) / (np.ptp(out) + 1e-6), 0, 1)


def palette(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` random saturated-ish colours, float [n, 3] in [0, 1]."""
    import cv2

    hsv = np.stack([rng.integers(0, 180, n), rng.integers(60, 230, n), rng.integers(70, 250, n)], -1)
    return cv2.cvtColor(hsv.astype(np.uint8)[None], cv2.COLOR_HSV2RGB)[0].astype(np.float32) / 255.0


def feature_rich(rng: np.random.Generator, h: int, w: int, shapes: int, base_rgb: np.ndarray,
                 scale: float = 1.0) -> np.ndarray:
    """A cluttered, printed-cloth-like texture [h, w, 3] float32: noisy base colour plus many shapes and lines."""
    import cv2

    noise = _noise_image(rng, h, w)
    fine = _noise_image(rng, h, w, octaves=3, base=64)
    img = base_rgb[None, None] * (0.65 + 0.45 * noise[..., None]) * (0.9 + 0.2 * fine[..., None])
    img = np.ascontiguousarray(np.rint(np.clip(img, 0, 1) * 255).astype(np.uint8))
    cols = palette(rng, shapes)
    for k in range(shapes):
        c = tuple(int(round(float(x) * 255)) for x in cols[k])
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        s = int(max(3, rng.uniform(6, 40) * scale))
        kind = int(rng.integers(0, 5))
        if kind == 0:
            cv2.circle(img, (x, y), s, c, -1, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, (x, y), (x + s, y + int(s * rng.uniform(0.4, 1.6))), c, -1, cv2.LINE_AA)
        elif kind == 2:
            pts = (np.array([x, y]) + rng.integers(-s, s, (3, 2))).astype(np.int32)
            cv2.fillPoly(img, [pts], c, cv2.LINE_AA)
        elif kind == 3:
            cv2.line(img, (x, y), (x + int(rng.integers(-3 * s, 3 * s)), y + int(rng.integers(-3 * s, 3 * s))),
                     c, int(max(1, s // 8)), cv2.LINE_AA)
        else:
            cv2.putText(img, "".join(chr(int(v)) for v in rng.integers(65, 91, 3)), (x, y),
                        cv2.FONT_HERSHEY_SIMPLEX, s / 25.0, c, max(1, s // 12), cv2.LINE_AA)
    return img.astype(np.float32) / 255.0


class Texture:
    """An RGB image [h, w, 3] float32 mapped onto ``extent`` metres (u across, v down), with a mip pyramid."""

    def __init__(self, image: np.ndarray, extent: tuple[float, float], wrap: bool = False) -> None:
        import cv2

        self.levels = [np.ascontiguousarray(image, dtype=np.float32)]
        while min(self.levels[-1].shape[:2]) > 8 and len(self.levels) < 10:
            self.levels.append(cv2.pyrDown(self.levels[-1]))
        self.extent = extent
        self.wrap = wrap
        self.texels_per_m = image.shape[1] / extent[0]

    def _bilinear(self, level: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        import cv2

        img = self.levels[level]
        h, w = img.shape[:2]
        n = len(u)
        cols = 512
        rows = -(-n // cols)
        mx = np.zeros(rows * cols, np.float32)
        my = np.zeros(rows * cols, np.float32)
        # cv2.pyrDown centres level-l pixel i on level-0 pixel 2^l i: scale level-0 pixel-centre coordinates
        h0, w0 = self.levels[0].shape[:2]
        mx[:n] = (u * (w0 / self.extent[0]) - 0.5) / 2**level
        my[:n] = (v * (h0 / self.extent[1]) - 0.5) / 2**level
        border = cv2.BORDER_WRAP if self.wrap else cv2.BORDER_REPLICATE
        out = cv2.remap(img, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR, borderMode=border)
        return out.reshape(-1, 3)[:n]

    def sample(self, u: np.ndarray, v: np.ndarray, footprint_m: np.ndarray) -> np.ndarray:
        """Colours [N, 3] at texture coordinates (m) for pixels covering ``footprint_m`` metres each."""
        lod = np.clip(np.log2(np.maximum(footprint_m * self.texels_per_m, 1e-6)), 0, len(self.levels) - 1.001)
        lo = np.floor(lod).astype(np.int64)
        frac = (lod - lo).astype(np.float32)[:, None]
        out = np.empty((len(u), 3), np.float32)
        for level in np.unique(lo):
            sel = np.flatnonzero(lo == level)
            a = self._bilinear(int(level), u[sel], v[sel])
            b = self._bilinear(int(level) + 1, u[sel], v[sel])
            out[sel] = a + (b - a) * frac[sel]
        return out


class Noise3D:
    """Seeded, smooth 3D value noise in [0, 1] (trilinear on a periodic 32^3 lattice)."""

    def __init__(self, rng: np.random.Generator, n: int = 32) -> None:
        self.n = n
        self.grid = rng.random((n, n, n)).astype(np.float32)

    def __call__(self, p: np.ndarray) -> np.ndarray:
        n = self.n
        p = np.asarray(p, dtype=np.float64)
        i0 = np.floor(p).astype(np.int64)
        f = p - i0
        f = f * f * (3 - 2 * f)
        out = np.zeros(len(p), np.float32)
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    w = ((f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1])
                         * (f[:, 2] if dz else 1 - f[:, 2]))
                    out += w * self.grid[(i0[:, 0] + dx) % n, (i0[:, 1] + dy) % n, (i0[:, 2] + dz) % n]
        return out


def charuco_image(squares: tuple[int, int], square_m: float, marker_m: float, dictionary: str,
                  px_per_square: int = 120) -> np.ndarray:
    """OpenCV's ChArUco board image, RGB float32 [h, w, 3] (white and black), one pixel per texel."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    board = cv2.aruco.CharucoBoard(squares, square_m, marker_m, d)
    img = board.generateImage((squares[0] * px_per_square, squares[1] * px_per_square), marginSize=0,
                              borderBits=1)
    return np.repeat(img[..., None].astype(np.float32) / 255.0, 3, axis=2) * 0.92 + 0.04
