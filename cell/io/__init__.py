"""Hardware behind small protocols, real and fake side by side (DESIGN.md §2, §9).

- :mod:`cell.io.ethercat`: the EtherCAT master side — the bus protocol and SOEM backend, the slaves' process
  images, CiA 402, bring-up, the drive handle, the bus supervisor; :mod:`cell.io.ethercat.fake` its in-process
  sibling with the slave models the emulator also runs.
- :mod:`cell.io.links`: the links between processes — jobs and their rings and WebSocket link, X-ray lines and
  their ring and file, the status endpoint.
- :mod:`cell.io.points` (valve, vacuum switch, encoder over a bus), :mod:`cell.io.cell_io` (the controller's
  handles on the configured chain), :mod:`cell.io.commands` (operator command sources).
"""
