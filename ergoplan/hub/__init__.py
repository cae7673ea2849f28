"""The localization hub: an overhead camera's frames -> each robot's pose in workpiece mm -> FIX messages.

    markers      the fiducial dictionary, the detector and corner refinement, the corner-marker board
    calibration  lens intrinsics (OpenCV YAML), the image -> workpiece homography, its file
    pose         detected marker corners -> robot centre and heading
    track        markers followed from frame to frame; windows and tiles for the lost
    render       drawing markers: the printable board and robot markers, and a synthetic overhead camera
                 (markers at known poses, perspective, lens, blur, noise)
    sources      frames with capture timestamps: a camera, a video, a folder, the renderer
    stream       FIX messages to each robot's link through the host transports
    run          the loop: detect, locate, send, with live statistics
"""
