"""What every part stands on: particle arrays and kinds, neighbour search, kernels, materials,
the scene file, symmetry planes, and a scene's boxes as particles."""
