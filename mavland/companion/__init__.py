"""The offboard companion app (`mavland fly`): camera -> policy (onnxruntime) -> MAVLink setpoints.

Torch-free by contract: nothing under `mavland.companion` may import torch (tested).
"""
