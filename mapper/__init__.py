"""mapper: measuring the target, in five sub-packages that depend on each other one way:

- ``camera``: the camera model (pinhole + OpenCV distortion), projection and its Jacobians, undistorted rays;
- ``detection``: reading videos and images, ArUco detection, the edge-fit corner refinement;
- ``calibration``: the ChArUco board and camera calibration (``ram board``, ``ram calibrate``);
- ``solve``: the pose graph, bundle adjustment and the map with its report (``ram map``);
- ``sim``: the simulator, its renderer and truth scoring (``ram simulate``), used by tests, benches and the demo.

``camera`` <- ``detection`` <- ``calibration``, ``solve``; ``sim`` may use all of them, and none of them uses
``sim`` (a test checks it).
"""
