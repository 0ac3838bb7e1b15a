"""The detect wing: stereo frames of a flight in, ``tracks.csv`` out (thesis 3.3-3.8).

``flight.py``   :func:`~throwcli.detect.flight.detect_flight` over every frame, parameter
                resolution against flight.toml, the tracks table and the summary
``frame.py``    :class:`~throwcli.detect.frame.FrameDetector`: one frame's radius window,
                track gate, triangulation, stereo verdict and track
``backend.py``  the one place that names the backends and builds their implementation
``base.py``     what the implementations share (:class:`~throwcli.detect.base.FrameSetup`,
                ``frame_seed``, the host triangulation)
``cpu.py``, ``opencv.py``, ``cuda.py``   the implementations (CUDA imported only when asked for)
"""
