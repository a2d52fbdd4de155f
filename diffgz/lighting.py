"""The HW4 lighting equation and the three interpolation modes (SPEC.md, Shading).

    C = Ks sum_L Ie (R.E)^s  +  Kd sum_L Ie (N.L)  +  Ka Ia,   clamped to [0, 1]

with E = (0, 0, -1) (image space, towards the eye), L used exactly as given (not
re-normalised) and R = 2 (N.L) N - L (not normalised), R.E clamped to [0, 1].
"""

from __future__ import annotations

import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name
from jaxtyping import Array, Float

from .safe import (
    materialized,
    materialized_gradient,
    safe_normalize_components,
    safe_pow,
    smooth_normalize_components,
)

EYE = (0.0, 0.0, -1.0)


# The name of the per-light terms (``jax.ad_checkpoint.checkpoint_name``): what a gradient
# keeps of the shading where it is rematerialised (``pipeline.shade``), with the listed rows.
LIGHT_TERMS = "diffgz_light_terms"


def lighting(
    N: Float[Array, "... 3"],
    Ka,
    Kd,
    Ks,
    spec,
    light_dir: Float[Array, "l 3"],
    light_color: Float[Array, "l 3"],
    ambient: Float[Array, "3"],
    sign_width=None,
) -> Float[Array, "... 3"]:
    """Colour of surface points with unit image-space normals N, clamped to [0, 1].

    The sign rule (HW4 slides, "Computing color: orientations"), per light:
    N.L > 0 and N.E > 0: lit; both < 0: the back face is lit (N and N.L flipped); signs
    differ, or either is exactly 0: that light contributes nothing. Flipping N leaves R
    unchanged (R = 2 (N.L) N - L is even in N), so only N.L changes sign.
    At the rule's boundaries (N.L or N.E crossing 0) the colour jumps; the gradient is that
    of the side the point is on, and 0 in N and L at exactly 0 (the light adds nothing).

    sign_width (soft mode; None: the rule as it is): the rule smoothed, each light weighed
    by ``sign_gate``, which is the rule itself where |N.L| and |N.E| are both at least
    sign_width and ramps continuously (C1) to 0 at either boundary, so that the colour is
    continuous in N and L everywhere; it goes to the rule as sign_width goes to 0.
    The clamps (R.E to [0, 1], the colour to [0, 1]) have zero gradient where they are
    active and, exactly at their ends, half the slope (JAX's rule for min/max ties); at
    R.E = 0 the power's own derivative is 0 (``safe_pow``), so the highlight's gradient is 0
    there. A saturated pixel (C >= 1) passes no gradient to anything that shades it.
    """
    # The components' gradients once into memory: XLA would redo this function's backward
    # pass in each of them (safe.materialized_gradient).
    # The components by jnp.unstack, whose gradient is one stack (``interpolate_channels``).
    Nx, Ny, Nz = materialized_gradient(jnp.unstack(N, axis=-1))
    NE = -Nz  # N.E with E = (0, 0, -1)
    # One light at a time, summed in order as the course's loop does (L is static, at most
    # 10), and one colour channel at a time: written out rather than as contractions or
    # broadcasts over a trailing axis of 3, which compile to slow reductions on the CPU
    # (in the gradient, too).
    if sign_width is not None:
        width = jnp.where(sign_width > 0, sign_width, 1)  # gamma > 0 is checked by rasterize
    diffuse, specular = [], []
    for l in range(light_dir.shape[0]):
        L = light_dir[l]
        NL = Nx * L[0] + Ny * L[1] + Nz * L[2]
        if sign_width is None:
            contributes = _same_sign(NL, NE)
            weigh = lambda term: jnp.where(contributes, term, 0)  # noqa: E731
        else:
            gate = sign_gate(NL, NE, width)
            weigh = lambda term: gate * term  # noqa: E731
        diffuse.append(weigh(jnp.abs(NL)))
        if Ks is not None:  # static: a scene without a specular term evaluates no power
            # R.E = -R_z = L_z - 2 (N.L) N_z, independent of the flip.
            RE = jnp.clip(L[2] - 2 * NL * Nz, 0, 1)
            specular.append(weigh(safe_pow(RE, spec)))
    if diffuse:
        # Per-light terms once into memory: the three channels below would each redo them.
        # The predicate tests N's first value (``materialized``'s key): in memory already.
        # Each term an array of its own (not stacked on a trailing axis: its reads, and its
        # gradient's writes, would be strided).
        terms = checkpoint_name(materialized(diffuse + specular, key=Nx), LIGHT_TERMS)
        diffuse, specular = terms[: len(diffuse)], terms[len(diffuse) :]
    channels = []
    for c in range(3):
        C = jnp.zeros_like(Nx)
        if Ks is not None:
            spec_sum = sum(specular[l] * light_color[l, c] for l in range(len(specular)))
            C = Ks[c] * spec_sum
        diffuse_sum = sum(diffuse[l] * light_color[l, c] for l in range(len(diffuse)))
        C = C + Kd[c] * diffuse_sum
        channels.append(jnp.clip(C + Ka[c] * ambient[c], 0, 1))
    return jnp.stack(channels, axis=-1)


def _ramp(x):
    """The smoothstep 3t^2 - 2t^3 of t = x clipped to [0, 1]: 0 for x <= 0, 1 for x >= 1."""
    t = jnp.clip(x, 0, 1)
    return t * t * (3 - 2 * t)


def _same_sign(NL, NE):
    """The sign rule: N.L and N.E both > 0 or both < 0 (either exactly 0: neither)."""
    return ((NL > 0) & (NE > 0)) | ((NL < 0) & (NE < 0))


def sign_gate(NL, NE, width):
    """How much a light counts under the smoothed sign rule: ramp(N.L / w) ramp(N.E / w) +
    ramp(-N.L / w) ramp(-N.E / w), ``_ramp`` the smoothstep on [0, 1]. 1 where N.L and N.E
    have one sign and both magnitudes are at least w, 0 where their signs differ or either
    is 0: the rule, continuous (and C1) in between.

    Computed as ramp(|N.L| / w) ramp(|N.E| / w) where the signs agree, else 0: where they
    agree one of the two products is that and the other exactly 0, and where they differ
    both hold a ramp of a negative number (exactly 0, with a zero derivative), so values and
    gradients are the same, bit for bit, with half the ramps (and the one of N.E shared by
    the lights), which XLA would otherwise keep as separate arrays."""
    both = _ramp(jnp.abs(NL) / width) * _ramp(jnp.abs(NE) / width)
    return jnp.where(_same_sign(NL, NE), both, 0)


def shade_vertices(normals_image, material, lights, ambient, sign_width=None):
    """Lighting at unit image-space normals of any shape (..., 3); sign_width: ``lighting``."""
    return lighting(
        normals_image,
        material.ka,
        material.kd,
        material.ks,
        material.spec,
        lights.direction,
        lights.color,
        ambient,
        sign_width,
    )


def renormalize(N, width=None):
    """Phong: interpolated normals are re-normalised at every pixel before shading. N: the
    three components (arrays of one shape), returned as such.

    width (soft mode's ``sign_width``; None: exactly N / |N|): N / s(|N|) with s(r) = r for
    r >= width and (r^2 + width^2) / (2 width) below (C1 at r = width). Interpolated between
    nearly opposite vertex normals (the course's teapot has such triangles at its poles),
    N passes close to 0 and N / |N| turns over within |N| of it: where N = 0 exactly the
    direction jumps. Below the width the normal instead shortens smoothly to 0, which the
    sign rule weighs as facing neither the light nor the eye; at or above it nothing
    changes, and as the width goes to 0 this goes to N / |N|."""
    if width is None:
        return safe_normalize_components(N)
    return smooth_normalize_components(N, width)
