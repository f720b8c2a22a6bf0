"""Tools around the core: throughput benchmark, reach and crossing starts, training curves,
t-SNE of the latent, USD recording and ONNX export."""

__all__ = ["bench", "crossing", "curves", "onnx_export", "reach", "tsne", "usd"]
