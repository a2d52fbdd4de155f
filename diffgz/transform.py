"""Vertex and normal transforms: the two matrix stacks of the Gz renderer.

Ximage (here Xsm) = Xsp . Xpi . Xiw . M1 . M2 ... multiplied on the right as each matrix is
pushed; Xnorm gets the rotation part of every pushed matrix, with Xsp and Xpi pushing the
identity (SPEC.md, Transforms; the HW4 slides' "2nd stack for normals").
"""

from __future__ import annotations

import jax.numpy as jnp

from .safe import safe_normalize


def rotation_part(M):
    """The 3x3 part of a 4x4 matrix, the translation dropped.

    The course's rule for the normal stack: exact for rotations and uniform scales (the scale
    vanishes when the normal is normalised), which is all HW4 pushes. We follow it rather than
    the inverse transpose, which would change the course's images (.7071 and .866 are not
    quite orthonormal).
    """
    return M[..., :3, :3]


def compose_stacks(Xsp, Xpi, Xiw, matrices):
    """Top of both stacks after pushing Xsp, Xpi, Xiw, then each model matrix in order.

    matrices: (M, 4, 4). Returns Xsm (4, 4) and Xnorm (3, 3). The products are accumulated
    left to right, as the course's stack does.
    """
    Xsm = Xsp @ Xpi @ Xiw
    Xnorm = rotation_part(Xiw)
    for k in range(matrices.shape[0]):  # M is static and small (at most 100)
        Xsm = Xsm @ matrices[k]
        Xnorm = Xnorm @ rotation_part(matrices[k])
    return Xsm, Xnorm


def to_screen(positions, Xsm):
    """Model-space vertices (T, 3, 3) to screen space (T, 3, 3) and an in-front mask (T,).

    Screen x, y are pixels (pixel centres at integers), z is depth in [0, 1) for points in
    front of the eye. A triangle with any vertex behind the eye (image-space z < 0: w <= 0
    or screen z < 0) is skipped, as in the course (SPEC.md, Transforms).
    """
    homogeneous = jnp.concatenate([positions, jnp.ones_like(positions[..., :1])], axis=-1)
    p = jnp.einsum("ij,tvj->tvi", Xsm, homogeneous)
    w = p[..., 3:4]
    in_front_v = (w[..., 0] > 0) & (p[..., 2] >= 0)
    safe_w = jnp.where(w > 0, w, 1)
    screen = p[..., :3] / safe_w
    return screen, jnp.all(in_front_v, axis=-1)


def normals_to_image(normals, Xnorm):
    """Model-space vertex normals (T, 3, 3) to unit image-space normals (T, 3, 3)."""
    return safe_normalize(jnp.einsum("ij,tvj->tvi", Xnorm, normals))
