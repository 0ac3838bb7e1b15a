"""Plain-numpy reference implementations of every kernel (the independent references).

They live in one module per stage and are gathered here, so a test or a benchmark can say
``import naive`` and find any of them:

- ``naive_canny``: background subtraction, Gaussian, Sobel, NMS, hysteresis, auto thresholds
- ``naive_circles``: circle drawing, Hough accumulator, circumcircle, RANSAC scores, LS fit
- ``naive_knn``: the brute-force sliding k-NN match
- ``naive_predict``: the full-horizon weighted prediction sum
- ``naive_simulate``: RK4 flight, sensor model, sphere coverage
"""

from naive_canny import *  # noqa: F401,F403
from naive_circles import *  # noqa: F401,F403
from naive_knn import *  # noqa: F401,F403
from naive_predict import *  # noqa: F401,F403
from naive_simulate import *  # noqa: F401,F403
