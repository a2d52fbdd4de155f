"""The renderer's defaults, in one place and importable without JAX (the command lines read
them to build their --help)."""

INTERP_MODES = ("flat", "color", "normals")  # HW4's GZ_FLAT, GZ_COLOR (Gouraud), GZ_NORMALS (Phong)
MODES = ("hard", "soft")
LISTINGS = ("auto", "always")  # shading: listed rows by the image's size, or always
DEFAULT_SIGMA = 0.5  # soft mode: coverage blur, pixels
DEFAULT_GAMMA = 0.01  # soft mode: depth temperature, of the scene's depth range
DEFAULT_K = 4  # soft mode: candidates kept per pixel
DEFAULT_BACKGROUND = (2048, 1792, 1536)  # 12-bit RGB: the course's references' background
