%YAML:1.0
---
# An example OpenCV calibration (the file cv2.calibrateCamera / a ChArUco calibration writes): a 160x160
# wide-angle camera with 1.5x the shipped policies' field of view (90.0 deg across its principal point's row, 60
# deg for the policies), moderate barrel distortion, a principal point off the centre and 0.3 % non-square
# pixels. `mavland eval --calibration configs/cameras/wide90_barrel.yaml` flies a card through it; docs/CAMERAS.md.
image_width: 160
image_height: 160
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 96.2564, 0., 81.2, 0., 96.5451, 78.4, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.21, 0.045, 0.0009, -0.0006, -0.004 ]
