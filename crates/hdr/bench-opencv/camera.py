"""An independent camera family for grading `hdr` against OpenCV.

Nothing here comes from the Rust code (neither `hdr::synth` nor the virtual
lab's DSLR): its own scenes, responses, noise and shutter model, written
from the physics of a consumer camera:

    electrons = Poisson(radiance * t_true * gain) + Normal(0, read)
    y         = clip(electrons / full_well, 0, 1)
    value     = response_c(y)            (per channel, in [0, 1])
    file      = JPEG(round(255 * value), quality), EXIF label of the speed

Shutter labels are the camera's nominal speeds (1/2000 ... 2 s); the true
time of label 1/2000 is 2^-11 s (the powers-of-two convention of the
project's shutter labels), times the case's shutter error.
"""

import math

import numpy as np
from PIL import Image, TiffImagePlugin

# Labels and their nominal times (powers of two, 2-stop steps).
LABELS = ["1/2000", "1/500", "1/125", "1/30", "1/8", "1/2", "2"]
NOMINAL = [2.0 ** k for k in (-11, -9, -7, -5, -3, -1, 1)]


# ---------------------------------------------------------------- responses


def _srgb(y):
    return np.where(y <= 0.0031308, 12.92 * y, 1.055 * np.power(y, 1 / 2.4) - 0.055)


def _rec709(y):
    return np.where(y < 0.018, 4.5 * y, 1.099 * np.power(y, 0.45) - 0.099)


def _log_sigmoid(y, centre, width):
    """Film-like S: a logistic in log2 exposure, 0 at black, 1 at y = 1."""
    u = np.log2(np.maximum(y, 1e-12))
    s = 1.0 / (1.0 + np.exp(-(u - centre) / width))
    top = 1.0 / (1.0 + math.exp(centre / width))
    return np.minimum(s / top, 1.0)


def _aces(y, exposure):
    """Narkowicz's fitted ACES filmic curve, normalised to 1 at y = 1."""
    def f(x):
        return x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14)
    return f(exposure * y) / f(exposure)


def _knee(y, knee_at, gamma):
    """Power law up to output `knee_at`, then a knee compressing the rest."""
    v = np.power(y, 1 / gamma)
    x0 = knee_at
    over = np.maximum(v - x0, 0.0)
    span = 1.0 - x0
    comp = x0 + span * (1.0 - np.exp(-over / span * 3.0)) / (1.0 - math.exp(-3.0))
    return np.where(v <= x0, v, comp)


def _camera_tone(y):
    """sRGB with a picture-style contrast S on the encoded value."""
    v = _srgb(y)
    return 0.6 * v + 0.4 * v * v * (3.0 - 2.0 * v)


def _log_cam(y):
    return np.log1p(200.0 * y) / math.log1p(200.0)


# name -> per-channel functions (R, G, B)
RESPONSES = {
    "gamma22": [lambda y: np.power(y, 1 / 2.2)] * 3,
    "srgb": [_srgb] * 3,
    "s_curve": [lambda y: _log_sigmoid(y, -2.5, 1.4)] * 3,
    "s_per_channel": [
        lambda y: _log_sigmoid(y, -2.2, 1.2),
        lambda y: _log_sigmoid(y, -2.6, 1.45),
        lambda y: _log_sigmoid(y, -3.0, 1.7),
    ],
    "gamma_per_channel": [
        lambda y: np.power(y, 1 / 1.8),
        lambda y: np.power(y, 1 / 2.2),
        lambda y: np.power(y, 1 / 2.7),
    ],
    "filmic": [lambda y: _aces(y, 6.0)] * 3,
    "filmic_per_channel": [
        lambda y: _aces(y, 5.0),
        lambda y: _aces(y, 6.5),
        lambda y: _aces(y, 8.0),
    ],
    "knee": [lambda y: _knee(y, 0.85, 2.2)] * 3,
    "camera_tone": [_camera_tone] * 3,
    "rec709": [_rec709] * 3,
    "log": [_log_cam] * 3,
}


def response(name, y):
    """Applies the named response per channel to linear y (H x W x 3)."""
    fs = RESPONSES[name]
    return np.stack([fs[c](np.clip(y[..., c], 0.0, 1.0)) for c in range(3)], axis=-1)


def inverse_tables(name, n=256):
    """Per channel, the mean linear signal of each 8-bit level (the true curve)."""
    y = np.exp(np.linspace(math.log(1e-9), 0.0, 200001))
    out = []
    for c in range(3):
        v = RESPONSES[name][c](y) * 255.0
        lin = np.empty(n)
        for z in range(n):
            lo, hi = z - 0.5, z + 0.5
            sel = (v >= lo) & (v < hi)
            if sel.any():
                lin[z] = y[sel].mean()
            else:
                lin[z] = np.interp(z, v, y)
        lin = np.maximum(lin, 1e-9)
        # strictly increasing, top level at 1
        for z in range(1, n):
            if lin[z] <= lin[z - 1]:
                lin[z] = lin[z - 1] * (1 + 1e-6)
        out.append(lin)
    return out


# ------------------------------------------------------------------- scenes


def _smooth_noise(rng, h, w, cells, octaves=4):
    """Sum of bilinearly upsampled random grids (value noise), mean 0."""
    total = np.zeros((h, w))
    amp = 1.0
    for o in range(octaves):
        gh, gw = cells * 2 ** o + 2, int(cells * 2 ** o * w / h) + 2
        grid = rng.standard_normal((gh, gw))
        ys = np.linspace(0, gh - 1.001, h)
        xs = np.linspace(0, gw - 1.001, w)
        y0, x0 = ys.astype(int), xs.astype(int)
        fy, fx = (ys - y0)[:, None], (xs - x0)[None, :]
        g00 = grid[y0][:, x0]
        g01 = grid[y0][:, x0 + 1]
        g10 = grid[y0 + 1][:, x0]
        g11 = grid[y0 + 1][:, x0 + 1]
        total += amp * ((1 - fy) * ((1 - fx) * g00 + fx * g01) + fy * ((1 - fx) * g10 + fx * g11))
        amp *= 0.5
    return total / 1.5


def _disc(h, w, cy, cx, r):
    yy, xx = np.mgrid[0:h, 0:w]
    d = np.hypot(yy - cy, xx - cx)
    return d, d <= r


def scene(kind, h, w, rng):
    """Linear radiance (H x W x 3, arbitrary units) and the exposure (s) at
    which its median reaches about 18 % of full scale."""
    yy = np.linspace(0, 1, h)[:, None] * np.ones((1, w))
    tex = _smooth_noise(rng, h, w, 3)
    fine = _smooth_noise(rng, h, w, 24, 2)
    img = np.zeros((h, w, 3))
    if kind in ("sun", "sunset"):
        horizon = 0.55 + 0.1 * rng.random()
        sky_col = np.array([0.55, 0.75, 1.0]) if kind == "sun" else np.array([1.0, 0.6, 0.35])
        sky = (1.0 - 0.6 * yy)[..., None] * sky_col * np.exp(0.25 * tex)[..., None]
        ground_col = np.array([0.35, 0.3, 0.2]) * (0.05 if kind == "sun" else 0.02)
        ground = ground_col * np.exp(0.8 * tex + 0.6 * fine)[..., None]
        img = np.where((yy < horizon)[..., None], sky, ground)
        cy = h * (0.2 if kind == "sun" else horizon - 0.06)
        cx = w * (0.25 + 0.5 * rng.random())
        d, core = _disc(h, w, cy, cx, 0.018 * h + 2)
        ratio = 10 ** (4 + rng.random())  # sun 1e4 .. 1e5 over the sky
        glow = 8.0 * np.exp(-d / (0.06 * h))
        img = img + glow[..., None] * sky_col
        img[core] = ratio * np.array([1.0, 0.95, 0.85 if kind == "sun" else 0.6])
        key = 2.0 ** -8
    elif kind == "overcast":
        sky = (1.0 - 0.3 * yy) * np.exp(0.15 * tex)
        img = np.stack([sky * 0.95, sky, sky * 1.05], -1)
        trees = (yy > 0.4 + 0.15 * tex) & True
        dark = np.array([0.05, 0.07, 0.04])[None, None] * np.exp(1.0 * fine + 0.8 * tex)[..., None]
        img = np.where(trees[..., None], dark, img)
        key = 2.0 ** -6
    elif kind == "forest":
        leaf = np.exp(1.6 * fine + 1.2 * tex)
        img = np.stack([0.03 * leaf, 0.06 * leaf, 0.02 * leaf], -1)
        gaps = (fine + 0.6 * tex) > 1.2
        img[gaps] = np.array([0.8, 0.9, 1.0]) * 2.0
        key = 2.0 ** -3
    elif kind == "interior":
        room = 0.01 * np.exp(0.5 * tex + 0.3 * fine)
        img = np.stack([room * 1.1, room, room * 0.8], -1)
        wy0, wy1 = int(0.15 * h), int(0.55 * h)
        wx0 = int((0.1 + 0.4 * rng.random()) * w)
        wx1 = wx0 + int(0.3 * w)
        outside = 3.0 * np.exp(0.5 * fine[wy0:wy1, wx0:wx1])
        img[wy0:wy1, wx0:wx1] = outside[..., None] * np.array([0.8, 0.9, 1.0])
        d, core = _disc(h, w, 0.75 * h, 0.8 * w, 0.03 * h)
        img += (0.2 * np.exp(-d / (0.1 * h)))[..., None] * np.array([1.0, 0.8, 0.5])
        img[core] = np.array([60.0, 45.0, 25.0])
        key = 2.0 ** -2
    elif kind == "night":
        base = 0.0005 * np.exp(0.6 * tex + 0.4 * fine)
        img = np.stack([base * 0.8, base * 0.9, base * 1.2], -1)
        for _ in range(5):
            cy, cx = h * (0.3 + 0.4 * rng.random()), w * rng.random()
            d, core = _disc(h, w, cy, cx, 0.012 * h + 1.5)
            pool = 0.05 * np.exp(-d / (0.12 * h)) + 0.5 * np.exp(-d / (0.02 * h))
            img += pool[..., None] * np.array([1.0, 0.75, 0.4])
            img[core] = np.array([200.0, 150.0, 80.0])
        key = 2.0 ** 0
    else:
        raise ValueError(kind)
    img = np.maximum(img, 1e-7)
    med = np.median(img.mean(-1))
    return img / med * (0.18 / key), key


SCENES = ["sun", "overcast", "forest", "interior", "night", "sunset"]

# (full well e-, read noise e-): clean, typical, noisy
NOISE = [(60000.0, 2.5), (15000.0, 5.0), (4000.0, 9.0)]
QUALITIES = [70, 75, 80, 85, 90, 95, 98]
SHUTTERS = ["none", "random", "trend"]


def shutter_errors(mode, rng):
    """True time / nominal time, in stops, per shot."""
    n = len(NOMINAL)
    if mode == "none":
        return np.zeros(n)
    if mode == "random":
        return rng.uniform(-1 / 3, 1 / 3, n)
    # a slow, monotone drift of the shutter with speed (like a worn curtain)
    return np.linspace(-0.03, 0.03, n) + 0.02


def case(i):
    """The parameters of case `i` (deterministic)."""
    names = list(RESPONSES)
    return {
        "id": i,
        "response": names[i % len(names)],
        "scene": SCENES[(i // 2) % len(SCENES)],
        "shutter": SHUTTERS[i % 3],
        "quality": QUALITIES[(i * 3 + i // 7) % len(QUALITIES)],
        "noise": (i // 5) % 3,
        "seed": 1000 + i,
    }


def _exif(label):
    ex = Image.Exif()
    sub = ex.get_ifd(0x8769)
    if "/" in label:
        num, den = 1, int(label.split("/")[1])
    else:
        num, den = int(label), 1
    sub[0x829A] = TiffImagePlugin.IFDRational(num, den)  # ExposureTime
    sub[0x829D] = TiffImagePlugin.IFDRational(8, 1)  # FNumber
    sub[0x8827] = 100  # ISO
    return ex


def render(params, out_dir, h=320, w=480):
    """Writes the bracket's JPEGs; returns truth (radiance, true times)."""
    rng = np.random.default_rng(params["seed"])
    radiance, _ = scene(params["scene"], h, w, rng)
    err = shutter_errors(params["shutter"], rng)
    true_t = [t * 2.0 ** e for t, e in zip(NOMINAL, err)]
    fw, read = NOISE[params["noise"]]
    files = []
    for k, (label, t) in enumerate(zip(LABELS, true_t)):
        mean_e = np.minimum(radiance * t, 4.0) * fw
        e = rng.poisson(mean_e).astype(np.float64) + rng.normal(0.0, read, mean_e.shape)
        y = np.clip(e / fw, 0.0, 1.0)
        v = response(params["response"], y)
        q = np.clip(np.round(255.0 * v), 0, 255).astype(np.uint8)
        path = f"{out_dir}/shot{k}.jpg"
        Image.fromarray(q, "RGB").save(path, quality=params["quality"], exif=_exif(label))
        files.append(path)
    return radiance, true_t, files


def seen_mask(params, radiance, true_t, lo=0.04, hi=0.96):
    """Pixels some shot sees, in every channel, between lo and hi of the
    output range (expected value, no noise) and above 3 read-noise sigmas."""
    fw, read = NOISE[params["noise"]]
    seen = np.zeros(radiance.shape[:2], bool)
    for t in true_t:
        y = np.clip(radiance * t, 0, 1)
        v = response(params["response"], y)
        ok = ((v > lo) & (v < hi) & (y * fw > 3 * read)).all(-1)
        seen |= ok
    return seen
