"""PyTorch definitions of every Dynam3D network with the reference's parameter names, and checkpoint loaders."""
