"""The open skeleton tracker: MediaPipe Pose on colour, lifted to NiTE's 15 joints by registered depth
(or, without depth, by MediaPipe's world landmarks, a field of view and feet on the floor). No bpy.

In-process API (what ``kinect-mocap track`` and the validation baselines use)
-------------------------------------------------------------------------------
``tracker.pose``::

    from kinect_mocap.tracker.pose import Intrinsics, PoseTracker

    intr = Intrinsics(fx=525, fy=525, cx=319.5, cy=239.5, width=640, height=480)   # or None: monocular
    tracker = PoseTracker(intr)                 # keyword options: see PoseTracker's docstring
    est = tracker.process(rgb, depth_mm, timestamp_s)
    #   rgb       uint8 (H, W, 3), RGB order (not OpenCV's BGR)
    #   depth_mm  uint16 (H, W) millimetres registered to the colour pixel grid, 0 = no reading; or None
    #   timestamp_s  float seconds (monotonic within a source; only differences matter)
    est.detected            # bool: a performer was found (and is the locked one)
    est.joints_mm           # (15, 3) float64, sensor space (NiTE axes: X right, Y up, Z away from the camera),
                            #          joint order core.joints.JOINTS; NaN rows where not detected
    est.confidence          # (15,) float64 in [0, 1], from MediaPipe's visibility; 0 where NaN
    est.from_depth          # (15,) bool: the joint's 3D came from the depth image (else model geometry)
    est.landmarks_mm        # (33, 3) the lifted landmarks in sensor mm, before the 33 -> 15 mapping
    est.mediapipe           # MediaPipeResult: the one MediaPipe run of this frame, for baselines
    est.mediapipe.landmarks_px   # (33, 2) float64 pixel coordinates (x right, y down) in the colour image
    est.mediapipe.landmarks_z    # (33,) MediaPipe's relative image depth, scaled to pixels (x's scale)
    est.mediapipe.world_m        # (33, 3) MediaPipe world landmarks in metres, as MediaPipe gives them
                                 #          (origin between the hips, x image-right, y DOWN, z toward-ish camera
                                 #          negative = nearer); convert with pose.mp_world_to_sensor
    est.mediapipe.visibility     # (33,)  est.mediapipe.presence (33,)
    tracker.close()

``tracker.mapping`` holds the 33 -> 15 landmark mapping (weights per NiTE joint, documented and measured).
``tracker.sources`` opens frame sources (OpenNI2 device / ``.oni``, webcam / video file, TUM RGB-D folder);
``tracker.session`` runs a source through a PoseTracker into take/stream records.
"""
