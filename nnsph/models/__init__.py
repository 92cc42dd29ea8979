"""Networks and their model file: the per-cell MLP (`mlp`, with its compiled forward pass in
`mlp_fused`), the whole-field U-Net (`unet`), and `modelfile` (save/load, architecture registry)."""
