"""Warp kernels of apricot: superquadric SDF, contact-state classification, reward."""
