"""Training of the networks in `nnsph.models`: the per-cell MLP (`mlp`) and the U-Net (`unet`)."""
