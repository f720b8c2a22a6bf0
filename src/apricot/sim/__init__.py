"""The simulated world: the hand and superquadric scene, the shape table, N batched MuJoCo-Warp
worlds on one device, the initial grasp and the banks of stored initial states."""

__all__ = ["bank", "grasp", "scene", "shapes", "stability", "worlds"]
