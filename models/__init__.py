"""The trajectory network: parameterisation, input encoding and normalisation, checkpoints.

`parameterisation` maps trajectories on the OCP grid to flat vectors and back, `network` is the
PyTorch module, `checkpoint` saves and loads it as safetensors plus JSON. Every module but
`parameterisation` imports PyTorch.
"""
