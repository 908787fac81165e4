%YAML:1.0
---
# stereo_ro intrinsics (OpenCV stereo_calib keys): M1 D1 left camera, M2 D2 right camera.
M1: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 520., 0., 319.5, 0., 520., 239.5, 0., 0., 1. ]
D1: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.12, 0.029999999999999999, 0.00050000000000000001,
       -0.00029999999999999997, 0. ]
image_width1: 640
image_height1: 480
model1: pinhole
M2: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 610., 0., 402., 0., 608., 296., 0., 0., 1. ]
D2: !!opencv-matrix
   rows: 1
   cols: 8
   dt: d
   data: [ 0.080000000000000002, -0.050000000000000003,
       -0.00040000000000000002, 0.00059999999999999995, 0.01, 0.25,
       -0.080000000000000002, 0.02 ]
image_width2: 800
image_height2: 600
model2: pinhole
