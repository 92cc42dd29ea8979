"""Training of the networks in `nnsph.models`: one loop (`loop.fit`: checkpoint, exact resume,
history, TensorBoard, progress), each architecture's pieces (`mlp`: the per-cell network and the
thesis cost; `unet`: the whole-field U-Net), and `registry`, which names them for `nnsph train`."""
