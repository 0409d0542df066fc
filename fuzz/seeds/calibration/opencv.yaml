%YAML:1.0
---
calibration_time: "Mon 01 Jan"
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 6.0e+02, 0., 3.2e+02, 0., 6.01e+02,
       2.4e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.28, 0.09, 1.0e-03, -5.0e-04, -0.012 ]
avg_reprojection_error: 0.21 # px
