"""Wire: what crosses to the firmware and the bus. The MAVLink dialect (pymavlink's generated
module, signing), the host's link to the firmware (`ArmLink`), and the CAN watcher. A lowest
layer: it imports nothing of host/ outside itself."""
