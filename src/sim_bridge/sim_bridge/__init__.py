"""pybullet stand-in for the Katana cell: arm, table, objects, camera and firmware emulator."""
