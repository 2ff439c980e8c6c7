"""What Aravis's own device discovery lists, as JSON (one object per
device: id, address, serial, model, vendor). Needs gir1.2-aravis-0.8 and
python3-gi; run only inside a network namespace (it broadcasts)."""
import json

import gi

gi.require_version("Aravis", "0.8")
from gi.repository import Aravis  # noqa: E402

Aravis.update_device_list()
devices = []
for i in range(Aravis.get_n_devices()):
    if Aravis.get_device_protocol(i) != "GigEVision":
        continue
    devices.append(
        {
            "id": Aravis.get_device_id(i),
            "address": Aravis.get_device_address(i),
            "serial": Aravis.get_device_serial_nbr(i),
            "model": Aravis.get_device_model(i),
            "vendor": Aravis.get_device_vendor(i),
        }
    )
print(json.dumps(devices))
