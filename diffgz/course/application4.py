"""Application4.cpp (CSCI 580 HW4), replayed line for line through diffgz's Gz API.

    python -m diffgz.course.application4 --asc ../shared/hw4/pot4.asc -o output.ppm

``--interp color`` is the ``#if 0`` branch (Gouraud); ``--default-camera`` skips the
``#if 1`` camera block, as for the course's pot4.g/p.ppm references.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from diffgz.asc import read_asc
from diffgz.course.app4 import (
    APP4_CAMERA,
    APP4_ROTATE_X,
    APP4_ROTATE_Y,
    APP4_SCALE,
    application4_flat_colors,
)
from diffgz.course.gz import (
    GZ_AMBIENT_COEFFICIENT,
    GZ_AMBIENT_LIGHT,
    GZ_COLOR,
    GZ_DIFFUSE_COEFFICIENT,
    GZ_DIRECTIONAL_LIGHT,
    GZ_DISTRIBUTION_COEFFICIENT,
    GZ_FAILURE,
    GZ_FLAT,
    GZ_INTERPOLATE,
    GZ_NORMAL,
    GZ_NORMALS,
    GZ_POSITION,
    GZ_RGB_COLOR,
    GZ_SPECULAR_COEFFICIENT,
    GZ_SUCCESS,
    GzBeginRender,
    GzCamera,
    GzFlushDisplay2File,
    GzFlushDisplay2FrameBuffer,
    GzFreeDisplay,
    GzFreeRender,
    GzGetDisplayParams,
    GzInitDisplay,
    GzLight,
    GzNewDisplay,
    GzNewFrameBuffer,
    GzNewRender,
    GzPushMatrix,
    GzPutAttribute,
    GzPutCamera,
    GzPutTriangle,
)
from diffgz.errors import DiffgzError

INTERP = {"flat": GZ_FLAT, "color": GZ_COLOR, "normals": GZ_NORMALS}


def shade(norm):
    """The application's flat colour for a triangle (its ``shade()``), from vertex 0's normal."""
    return tuple(application4_flat_colors(np.asarray(norm)[None, None, :])[0])


class Application4:
    def __init__(self, infile, outfile, interp="normals", app_camera=True):
        self.infile, self.outfile = infile, outfile
        self.interp, self.app_camera = interp, app_camera

    def Initialize(self):
        status = 0
        self.m_nWidth = 256  # frame buffer and display width
        self.m_nHeight = 256  # frame buffer and display height
        self.m_pFrameBuffer = GzNewFrameBuffer(self.m_nWidth, self.m_nHeight)
        self.m_pDisplay = GzNewDisplay(self.m_nWidth, self.m_nHeight)
        xRes, yRes = GzGetDisplayParams(self.m_pDisplay)
        self.m_pRender = GzNewRender(self.m_pDisplay)

        scale, rotateX, rotateY = APP4_SCALE, APP4_ROTATE_X, APP4_ROTATE_Y

        if self.app_camera:  # "#if 1": set up app-defined camera
            camera = GzCamera()
            camera.position = list(APP4_CAMERA["position"])
            camera.lookat = list(APP4_CAMERA["lookat"])
            camera.worldup = list(APP4_CAMERA["worldup"])
            camera.FOV = APP4_CAMERA["fov"]  # degrees
            status |= GzPutCamera(self.m_pRender, camera)

        # Start Renderer
        status |= GzBeginRender(self.m_pRender)

        # Light
        light1 = GzLight((-0.7071, 0.7071, 0), (0.5, 0.5, 0.9))
        light2 = GzLight((0, -0.7071, -0.7071), (0.9, 0.2, 0.3))
        light3 = GzLight((0.7071, 0.0, -0.7071), (0.2, 0.7, 0.3))
        ambientlight = GzLight((0, 0, 0), (0.3, 0.3, 0.3))

        # Material property
        specularCoefficient = (0.3, 0.3, 0.3)
        ambientCoefficient = (0.1, 0.1, 0.1)
        diffuseCoefficient = (0.7, 0.7, 0.7)

        # renderer is ready for frame --- define lights and shader at start of frame
        nameListLights = [GZ_DIRECTIONAL_LIGHT] * 3
        valueListLights = [light1, light2, light3]
        status |= GzPutAttribute(self.m_pRender, 3, nameListLights, valueListLights)

        nameListLights[0] = GZ_AMBIENT_LIGHT
        valueListLights[0] = ambientlight
        status |= GzPutAttribute(self.m_pRender, 1, nameListLights, valueListLights)

        # Tokens associated with shading
        nameListShader = [0] * 9
        valueListShader = [None] * 9
        nameListShader[0] = GZ_DIFFUSE_COEFFICIENT
        valueListShader[0] = diffuseCoefficient
        # Select either GZ_COLOR or GZ_NORMALS as interpolation mode
        nameListShader[1] = GZ_INTERPOLATE
        interpStyle = INTERP[self.interp]  # GZ_NORMALS: Phong shading
        valueListShader[1] = interpStyle
        nameListShader[2] = GZ_AMBIENT_COEFFICIENT
        valueListShader[2] = ambientCoefficient
        nameListShader[3] = GZ_SPECULAR_COEFFICIENT
        valueListShader[3] = specularCoefficient
        nameListShader[4] = GZ_DISTRIBUTION_COEFFICIENT
        specpower = 32
        valueListShader[4] = specpower
        status |= GzPutAttribute(self.m_pRender, 5, nameListShader, valueListShader)

        status |= GzPushMatrix(self.m_pRender, scale)
        status |= GzPushMatrix(self.m_pRender, rotateY)
        status |= GzPushMatrix(self.m_pRender, rotateX)
        return GZ_FAILURE if status else GZ_SUCCESS

    def Render(self):
        status = 0
        # Initialize Display
        status |= GzInitDisplay(self.m_pDisplay)
        # Tokens associated with triangle vertex values
        nameListTriangle = [GZ_POSITION, GZ_NORMAL]
        # I/O File open (the .asc reader checks every triangle and names file and line)
        mesh = read_asc(self.infile)
        # Walk through the list of triangles, set color and render each triangle
        for vertexList, normalList in zip(mesh.positions, mesh.normals):
            # Set up shading attributes for each triangle (only used for flat shading)
            color = shade(normalList[0])  # shade based on the norm of vert0
            GzPutAttribute(self.m_pRender, 1, [GZ_RGB_COLOR], [color])
            # Set the value pointers to the first vertex of the triangle, then feed it
            valueListTriangle = [vertexList, normalList]
            GzPutTriangle(self.m_pRender, 2, nameListTriangle, valueListTriangle)

        GzFlushDisplay2File(self.outfile, self.m_pDisplay)  # write out or update display to file
        GzFlushDisplay2FrameBuffer(self.m_pFrameBuffer, self.m_pDisplay)
        return GZ_FAILURE if status else GZ_SUCCESS

    def Clean(self):
        status = 0
        status |= GzFreeRender(self.m_pRender)
        status |= GzFreeDisplay(self.m_pDisplay)
        return GZ_FAILURE if status else GZ_SUCCESS


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m diffgz.course.application4", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--asc", required=True, help="the model, e.g. ../shared/hw4/pot4.asc")
    parser.add_argument(
        "-o", "--output", default="output.ppm", help="PPM to write (default output.ppm)"
    )
    parser.add_argument("--interp", choices=sorted(INTERP), default="normals")
    parser.add_argument("--default-camera", action="store_true", help="skip the #if 1 camera block")
    args = parser.parse_args(argv)
    app = Application4(args.asc, args.output, args.interp, app_camera=not args.default_camera)
    try:
        app.Initialize()
        app.Render()
        app.Clean()
    except DiffgzError as err:
        print(f"application4: error: {err}", file=sys.stderr)
        return 1
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
