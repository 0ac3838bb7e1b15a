"""throwcli: ball detection, stereo localisation and k-NN flight prediction for Transport-by-Throwing."""

__version__ = "0.1.0"
