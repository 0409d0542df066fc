image_width: 800
image_height: 600
camera_name: c
camera_matrix:
  rows: 3
  cols: 3
  data: [538.6, 0, 457.7, 0, 539.7, 297.0, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.3, 0.08, 0.0028, -0.00015, 0]
rectification_matrix: {rows: 3, cols: 3, data: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}
