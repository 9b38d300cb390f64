"""Training the trajectory network on a dataset (`armtraj train`): `armtraj.train.loop`.

The loop imports PyTorch; this package itself imports nothing.
"""
