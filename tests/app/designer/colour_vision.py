"""Colour science for the palette tests, in numpy: colour-blindness simulation, CIELAB, ΔE, contrast.

* Simulation: Machado, Oliveira & Fernandes (2009), severity 1.0, applied to linear RGB.
* CIELAB: sRGB (D65) to XYZ to L*a*b* with the D65 white.
* ΔE: CIEDE2000 (Sharma, Wu & Dalal 2005).
* Contrast: the WCAG 2 contrast ratio of relative luminances.
"""

from __future__ import annotations

import numpy as np

MACHADO = {
    "deuteranopia": np.array([[0.367322, 0.860646, -0.227968],
                              [0.280085, 0.672501, 0.047413],
                              [-0.011820, 0.042940, 0.968881]]),
    "protanopia": np.array([[0.152286, 1.052583, -0.204868],
                            [0.114503, 0.786281, 0.099216],
                            [-0.003882, -0.048116, 1.051998]]),
    "tritanopia": np.array([[1.255528, -0.076749, -0.178779],
                            [-0.078411, 0.930809, 0.147602],
                            [0.004733, 0.691367, 0.303900]]),
}
VISIONS = ("normal", *MACHADO)

SRGB_TO_XYZ = np.array([[0.4124564, 0.3575761, 0.1804375],
                        [0.2126729, 0.7151522, 0.0721750],
                        [0.0193339, 0.1191920, 0.9503041]])
D65_WHITE = SRGB_TO_XYZ.sum(axis=1)


def to_linear(rgb255: np.ndarray) -> np.ndarray:
    """sRGB in 0..255 (any shape ending in 3) to linear RGB in 0..1."""
    c = np.asarray(rgb255, dtype=float) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def to_srgb(linear: np.ndarray) -> np.ndarray:
    """Linear RGB in 0..1 to sRGB in 0..255 (floats, clipped)."""
    c = np.clip(linear, 0.0, 1.0)
    return 255.0 * np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


def simulate(rgb255: np.ndarray, vision: str) -> np.ndarray:
    """How ``rgb255`` looks under ``vision`` ("normal" or a key of :data:`MACHADO`), as sRGB 0..255."""
    rgb = np.asarray(rgb255, dtype=float)
    if vision == "normal":
        return rgb
    return to_srgb(to_linear(rgb) @ MACHADO[vision].T)


def lab(rgb255: np.ndarray) -> np.ndarray:
    """sRGB 0..255 to CIELAB (D65)."""
    xyz = to_linear(rgb255) @ SRGB_TO_XYZ.T / D65_WHITE
    eps, kappa = 216 / 24389, 24389 / 27
    f = np.where(xyz > eps, np.cbrt(xyz), (kappa * xyz + 16) / 116)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], axis=-1)


def delta_e2000(lab1: np.ndarray, lab2: np.ndarray) -> np.ndarray:
    """CIEDE2000 colour difference of two (broadcastable) arrays of L*a*b* triples."""
    L1, a1, b1 = np.moveaxis(np.asarray(lab1, dtype=float), -1, 0)
    L2, a2, b2 = np.moveaxis(np.asarray(lab2, dtype=float), -1, 0)
    c_mean = (np.hypot(a1, b1) + np.hypot(a2, b2)) / 2
    g = 0.5 * (1 - np.sqrt(c_mean ** 7 / (c_mean ** 7 + 25.0 ** 7)))
    a1p, a2p = (1 + g) * a1, (1 + g) * a2
    c1p, c2p = np.hypot(a1p, b1), np.hypot(a2p, b2)
    h1p = np.degrees(np.arctan2(b1, a1p)) % 360
    h2p = np.degrees(np.arctan2(b2, a2p)) % 360
    dLp, dCp = L2 - L1, c2p - c1p
    dh = h2p - h1p
    dh = np.where(dh > 180, dh - 360, np.where(dh < -180, dh + 360, dh))
    dh = np.where(c1p * c2p == 0, 0.0, dh)
    dHp = 2 * np.sqrt(c1p * c2p) * np.sin(np.radians(dh / 2))
    Lp, Cp = (L1 + L2) / 2, (c1p + c2p) / 2
    hsum = h1p + h2p
    hp = np.where(np.abs(h1p - h2p) > 180, np.where(hsum < 360, hsum + 360, hsum - 360), hsum) / 2
    hp = np.where(c1p * c2p == 0, hsum, hp)
    t = (1 - 0.17 * np.cos(np.radians(hp - 30)) + 0.24 * np.cos(np.radians(2 * hp))
         + 0.32 * np.cos(np.radians(3 * hp + 6)) - 0.20 * np.cos(np.radians(4 * hp - 63)))
    sl = 1 + 0.015 * (Lp - 50) ** 2 / np.sqrt(20 + (Lp - 50) ** 2)
    sc = 1 + 0.045 * Cp
    sh = 1 + 0.015 * Cp * t
    rt = (-2 * np.sqrt(Cp ** 7 / (Cp ** 7 + 25.0 ** 7))
          * np.sin(np.radians(60 * np.exp(-(((hp - 275) / 25) ** 2)))))
    return np.asarray(np.sqrt((dLp / sl) ** 2 + (dCp / sc) ** 2 + (dHp / sh) ** 2
                              + rt * (dCp / sc) * (dHp / sh)))


def seen_difference(c1: tuple[int, int, int], c2: tuple[int, int, int], vision: str) -> float:
    """ΔE2000 between two sRGB colours as ``vision`` sees them."""
    return float(delta_e2000(lab(simulate(np.array(c1), vision)), lab(simulate(np.array(c2), vision))))


def relative_luminance(rgb255: tuple[int, int, int]) -> float:
    """WCAG 2 relative luminance of an sRGB colour."""
    return float(to_linear(np.array(rgb255)) @ np.array([0.2126, 0.7152, 0.0722]))


def contrast_ratio(c1: tuple[int, int, int], c2: tuple[int, int, int]) -> float:
    """WCAG 2 contrast ratio (1..21) of two sRGB colours."""
    hi, lo = sorted((relative_luminance(c1), relative_luminance(c2)), reverse=True)
    return (hi + 0.05) / (lo + 0.05)
