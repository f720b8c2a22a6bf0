"""apricot: APriCoT in-hand tool manipulation on batched MuJoCo-Warp worlds."""

__version__ = "0.1.0"
