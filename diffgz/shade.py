"""The HW4 lighting equation and the three interpolation modes (SPEC.md, Shading).

    C = Ks sum_L Ie (R.E)^s  +  Kd sum_L Ie (N.L)  +  Ka Ia,   clamped to [0, 1]

with E = (0, 0, -1) (image space, towards the eye), L used exactly as given (not
re-normalised) and R = 2 (N.L) N - L (not normalised), R.E clamped to [0, 1].
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from .safe import safe_normalize, safe_pow

EYE = (0.0, 0.0, -1.0)


def lighting(
    N: Float[Array, "... 3"],
    Ka,
    Kd,
    Ks,
    spec,
    light_dir: Float[Array, "l 3"],
    light_color: Float[Array, "l 3"],
    ambient: Float[Array, "3"],
) -> Float[Array, "... 3"]:
    """Colour of surface points with unit image-space normals N, clamped to [0, 1].

    The sign rule (HW4 slides, "Computing color: orientations"), per light:
    N.L > 0 and N.E > 0: lit; both < 0: the back face is lit (N and N.L flipped); signs
    differ, or either is exactly 0: that light contributes nothing. Flipping N leaves R
    unchanged (R = 2 (N.L) N - L is even in N), so only N.L changes sign.
    At the rule's boundaries (N.L or N.E crossing 0) the colour jumps; the gradient is that
    of the side the point is on, and 0 in N at exactly 0. The final clamp has zero gradient
    where it is active.
    """
    NE = -N[..., 2:3]  # N.E with E = (0, 0, -1)
    # One light at a time, summed in order as the course's loop does (L is static, at most
    # 10); written out rather than as contractions, which fuse badly on the CPU.
    spec_sum = jnp.zeros_like(N)
    diffuse_sum = jnp.zeros_like(N)
    for l in range(light_dir.shape[0]):
        L, Ie = light_dir[l], light_color[l]
        NL = N[..., 0:1] * L[0] + N[..., 1:2] * L[1] + N[..., 2:3] * L[2]
        contributes = ((NL > 0) & (NE > 0)) | ((NL < 0) & (NE < 0))
        # R.E = -R_z = L_z - 2 (N.L) N_z, independent of the flip.
        RE = jnp.clip(L[2] - 2 * NL * N[..., 2:3], 0, 1)
        if Ks is not None:  # static: a scene without a specular term evaluates no power
            spec_sum = spec_sum + jnp.where(contributes, safe_pow(RE, spec), 0) * Ie
        diffuse_sum = diffuse_sum + jnp.where(contributes, jnp.abs(NL), 0) * Ie
    C = Kd * diffuse_sum
    if Ks is not None:
        C = Ks * spec_sum + C
    return jnp.clip(C + Ka * ambient, 0, 1)


def shade_vertices(normals_image, material, lights, ambient):
    """Lighting at unit image-space normals of any shape (..., 3)."""
    return lighting(
        normals_image,
        material.ka,
        material.kd,
        material.ks,
        material.spec,
        lights.direction,
        lights.color,
        ambient,
    )


def renormalize(N):
    """Phong: interpolated normals are re-normalised at every pixel before shading."""
    return safe_normalize(N)
