"""Bring-up of the whole PushCell cell: launch files, parameters and the main job."""
