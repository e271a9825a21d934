"""Vehicle links: one interface (base.VehicleLink), with cflib and MAVLink behind it."""
