#!/usr/bin/env python3
"""VTK's CPU ray caster (vtkFixedPointVolumeRayCastMapper, VTK 9.1) or its GPU ray caster
(vtkGPUVolumeRayCastMapper, on whatever OpenGL the X server has: Mesa llvmpipe under xvfb-run) on
the scene apbr-bench-cpu exported (--export-peer DIR): the same voxels, world placement, camera,
TF, step and image size. Renders --frames frames along a small orbit (the first at the
benchmark's camera), writes vtk_<mapper>_<shading>.f32 (RGBA float, row 0 at the top) and prints
the PSNR of the first frame's RGB against the project's reference (premultiplied over black, as
VTK composites over a black background). Float voxels that are NaN (no data) become the scene's
fill_value, where the TF gets an extra point of opacity 0: VTK has no missing values. Run under
xvfb-run; bench/peer_vtk.sh times it."""
import argparse
import json
import math
import os
import sys

import numpy as np
import vtk
from vtk.util import numpy_support


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--scene", required=True, help="the folder apbr-bench-cpu --export-peer wrote")
    parser.add_argument("--frames", type=int, default=2)
    parser.add_argument("--shading", choices=["unshaded", "shaded"], default="unshaded")
    parser.add_argument("--threads", type=int, default=0, help="VTK's thread count (0: its default, all cores)")
    parser.add_argument("--mapper", choices=["fixed-point", "gpu"], default="fixed-point")
    args = parser.parse_args()
    scene = json.load(open(os.path.join(args.scene, "scene.json")))
    dims = scene["dims"]
    if scene["type"] not in ("uint8", "float32"):
        sys.exit("peer_vtk.py: only uint8 and float32 voxels")
    voxels_path = os.path.join(args.scene, "voxels.raw")
    fill = None
    if scene["type"] == "float32":
        voxels = np.fromfile(voxels_path, dtype="<f4")
        if np.isnan(voxels).any():
            fill = float(scene["fill_value"])
            voxels = np.where(np.isnan(voxels), np.float32(fill), voxels)
            voxels_path = os.path.join(args.scene, "voxels_filled.raw")
            voxels.astype("<f4").tofile(voxels_path)
    if args.threads > 0:
        vtk.vtkMultiThreader.SetGlobalMaximumNumberOfThreads(args.threads)

    # Index space as the image (spacing 1, origin 0, cell-centred voxels at integer points) and
    # the world placement as the volume's matrix: the same map the project uses.
    reader = vtk.vtkImageReader2()
    reader.SetFileName(voxels_path)
    reader.SetFileDimensionality(3)
    if scene["type"] == "uint8":
        reader.SetDataScalarTypeToUnsignedChar()
    else:
        reader.SetDataScalarTypeToFloat()
        reader.SetDataByteOrderToLittleEndian()
    reader.SetNumberOfScalarComponents(1)
    reader.SetDataExtent(0, dims[0] - 1, 0, dims[1] - 1, 0, dims[2] - 1)
    reader.SetDataSpacing(1.0, 1.0, 1.0)
    reader.SetDataOrigin(0.0, 0.0, 0.0)
    reader.FileLowerLeftOn()  # rows are stored y = 0 first; without this VTK flips y
    reader.Update()

    colour = vtk.vtkColorTransferFunction()
    for v, r, g, b in scene["colour"]:
        colour.AddRGBPoint(v, r, g, b)
    opacity = vtk.vtkPiecewiseFunction()
    if fill is not None:
        opacity.AddPoint(fill, 0.0)
    for v, a in scene["opacity"]:
        opacity.AddPoint(v, a)
    prop = vtk.vtkVolumeProperty()
    prop.SetColor(colour)
    prop.SetScalarOpacity(opacity)
    prop.SetScalarOpacityUnitDistance(scene["dt_ref"])
    prop.SetInterpolationTypeToLinear()
    if args.shading == "shaded":
        sh = scene["shading"]
        prop.ShadeOn()
        prop.SetAmbient(sh["ambient"])
        prop.SetDiffuse(sh["diffuse"])
        prop.SetSpecular(sh["specular"])
        prop.SetSpecularPower(sh["shininess"])
    else:
        prop.ShadeOff()

    if args.mapper == "fixed-point":
        mapper = vtk.vtkFixedPointVolumeRayCastMapper()
        mapper.SetImageSampleDistance(1.0)
        if args.threads > 0:
            mapper.SetNumberOfThreads(args.threads)
    else:
        mapper = vtk.vtkGPUVolumeRayCastMapper()
        mapper.SetUseJittering(0)  # a fixed sample pattern, as the project's expected estimator
    mapper.SetInputConnection(reader.GetOutputPort())
    mapper.AutoAdjustSampleDistancesOff()
    mapper.SetSampleDistance(scene["sample_distance"])

    volume = vtk.vtkVolume()
    volume.SetMapper(mapper)
    volume.SetProperty(prop)
    matrix = vtk.vtkMatrix4x4()
    matrix.DeepCopy(scene["world_from_index"])
    volume.SetUserMatrix(matrix)

    renderer = vtk.vtkRenderer()
    renderer.AddVolume(volume)
    renderer.SetBackground(0.0, 0.0, 0.0)
    renderer.SetBackgroundAlpha(0.0)
    window = vtk.vtkRenderWindow()
    window.SetOffScreenRendering(1)
    window.SetAlphaBitPlanes(1)
    window.SetSize(scene["width"], scene["height"])
    window.AddRenderer(renderer)

    cam = scene["camera"]
    camera = renderer.GetActiveCamera()
    camera.SetPosition(*cam["eye"])
    camera.SetFocalPoint(*cam["target"])
    camera.SetViewUp(*cam["up"])
    camera.SetViewAngle(cam["fov_y_degrees"])
    camera.SetClippingRange(cam["near"], cam["far"])

    first = None
    for frame in range(args.frames):
        if frame > 0:
            camera.Azimuth(2.0)  # a camera path: every frame is rendered afresh
            camera.SetClippingRange(cam["near"], cam["far"])
        window.Render()
        if frame == 0:
            grab = vtk.vtkWindowToImageFilter()
            grab.SetInput(window)
            grab.SetInputBufferTypeToRGBA()
            grab.ReadFrontBufferOff()
            grab.Update()
            image = grab.GetOutput()
            w, h, _ = image.GetDimensions()
            pixels = numpy_support.vtk_to_numpy(image.GetPointData().GetScalars()).reshape(h, w, 4)
            first = pixels[::-1].astype(np.float32) / 255.0  # VTK's row 0 is the bottom

    first.tofile(os.path.join(args.scene, "vtk_%s_%s.f32" % (args.mapper, args.shading)))
    reference = np.fromfile(os.path.join(args.scene, "reference_%s.f32" % args.shading), dtype=np.float32)
    reference = reference.reshape(scene["height"], scene["width"], 4)
    mse = float(np.mean((first[..., :3] - np.clip(reference[..., :3], 0.0, 1.0)) ** 2))
    psnr = math.inf if mse == 0.0 else 10.0 * math.log10(1.0 / mse)
    times = os.times()
    print("vtk %s %s: PSNR %.2f dB (RGB, against the reference), %d frames, cpu %.3f s" %
          (args.mapper, args.shading, psnr, args.frames, times.user + times.system))


if __name__ == "__main__":
    main()
