%YAML 1.2
---
image_width: 1280
image_height: 960
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 700., 0., 640., 0., 700., 480., 0., 0., 1. ]
distortion_coefficients: !!opencv-nd-matrix
   sizes: [ 1000000, 1000000 ]
   dt: d
   data: [ 0, 0 ]
