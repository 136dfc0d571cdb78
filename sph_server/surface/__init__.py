"""The free surface: which particles are on it, its reconstruction as a mesh for the ray tracer,
surface tension and Marangoni forces, recoil pressure, and keyhole measures."""
