# An example ROS camera_info calibration (the ost.yaml that ROS's camera_calibration writes),
# for a 1280x720 downward camera; `camera.calibration` in example-calibrated.toml reads it.
# Values are illustrative, not of a real lens.
image_width: 1280
image_height: 720
camera_name: down
camera_matrix:
  rows: 3
  cols: 3
  data: [1012.4, 0, 643.1, 0, 1009.8, 357.6, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.0921, 0.0734, 0.00041, -0.00022, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [1012.4, 0, 643.1, 0, 0, 1009.8, 357.6, 0, 0, 0, 1, 0]
