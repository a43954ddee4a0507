<?xml version="1.0"?>
<opencv_storage>
<image_width>1280</image_width>
<image_height>960</image_height>
<camera_matrix type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    700. 0. 640. 0. 700. 480. 0. 0. 1.</data></camera_matrix>
<distortion_coefficients type_id="opencv-nd-matrix">
  <sizes>
    5</sizes>
  <dt>d</dt>
  <data>
    0.1 -0.2 .nan 0. 0.</data></distortion_coefficients>
</opencv_storage>
