"""The localization hub: an overhead camera's frames -> each robot's pose in workpiece mm -> FIX messages.

    markers      the fiducial dictionary, the detector, and the workpiece's corner-marker board
    calibration  lens intrinsics (OpenCV YAML), the image -> workpiece homography, its file
    pose         detected marker corners -> robot centre and heading
    render       a synthetic overhead camera: markers drawn at known poses, perspective, blur, noise
    sources      frames with capture timestamps: a camera, a video, a folder, the renderer
    stream       FIX messages to each robot's link through the host transports
    run          the loop: detect, locate, send, with live statistics
"""
