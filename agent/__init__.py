"""The robot: wire types, the pure controller and the robot process (no world/viz imports)."""
