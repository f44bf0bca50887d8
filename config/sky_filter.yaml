# Default parameters of the sky_filter node (loaded by launch/sky_filter.launch.py); every
# parameter is described in docs/topics-and-parameters.md.
# sky_threshold and mask.threshold are not set here: their defaults are the no-harm operating
# thresholds recorded in the model file, and they follow the model when the model changes. Set
# them to override (0..1; higher removes less). orb.patch_size and orb.score_type are read from
# the model file.
# "/**": every node given this file, in any namespace. ROS 2 matches a section to the node's full
# name, so a section keyed "sky_filter" would be ignored, silently, by /front/sky_filter.
/**:
  ros__parameters:
    model: auto               # auto (default for colour frames, mono for mono8/mono16), default,
                              # mono, blur, or the path of a model file
    orb:
      n_features: 2000
      scale_factor: 1.2
      n_levels: 8
      edge_threshold: 31
      first_level: 0
      fast_threshold: 20
    fov:
      mode: auto              # auto | circle | dual | file | none
      center_x: 0.0           # circle / dual: the (first) lens circle, pixels
      center_y: 0.0
      radius: 0.0
      center2_x: 0.0          # dual: the second lens circle, pixels
      center2_y: 0.0
      radius2: 0.0
      mask_file: ""
      margin: 8.0
    mask:
      dilate_px: 0            # grow the masked sky by this many pixels (docs/masks.md)
      keypoint_votes: 0       # 0: the cell forest alone (the same mask on every route, no ORB for
                              # it); N: a cell with >= N keypoints, >= keypoint_share sky, is sky
      keypoint_share: 0.8
    camera:
      orientation: unknown    # forward: the ground below camera.horizon_row is never sky;
                              # gravity: never sky below the horizontal (imu + camera_info);
                              # up: no rule; unknown: without a lens circle, the mask's sky
                              # regions must reach an edge of the frame or cover a fifth of it
      horizon_row: 0.5        # forward: the horizon's row, share of the frame height from the top
      below_horizon: 0.05     # forward: never sky further than this share below the horizon
      horizon_from_camera_info: true  # forward: the horizon at camera_info's cy when it arrives
      below_horizon_deg: 5.0  # gravity: never sky more than this many degrees below horizontal
      imu_to_camera: optical  # gravity: the imu frame: optical, body, or "qx qy qz qw"
    publish_sky_keypoints: false
    publish_image_masked: false   # ~/image_masked, computed only while subscribed
    max_image_pixels: 16000000
    opencv_threads: 0         # 0 = auto: one thread, OpenCV's pool (a thread per core) on the
                              # keypoint route once one thread falls behind the camera; 1 = one
                              # thread whatever is dropped (docs/speed.md)
    qos:
      reliable: false         # false = sensor-data QoS (best effort)
      depth: 5
    input:
      compressed: false       # true = subscribe to image/compressed instead of image
