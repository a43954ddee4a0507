%YAML:1.0
---
image_width: 1280
image_height: 960
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 700., 0., 6.3929999999999995e+02, 0., 707.,
       4.8169999999999999e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 8
   dt: d
   data: [ 4.0999999999999998e-01, -1.2000000000000000e-01,
       1.2999999999999999e-03, -8.9999999999999998e-04,
       .Nan, 7.0999999999999996e-01,
       -5.0000000000000003e-02, 7.0000000000000007e-02 ]
avg_reprojection_error: 2.5000000000000000e-01
