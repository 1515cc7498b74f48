"""The in-process EtherCAT bus (:mod:`.fake_bus`) and the slave models it and the emulator run
(:mod:`.slave_models`, :mod:`.drive_model`); :mod:`.chain` builds them for the configured chain; :mod:`.ports`
is what a plant reads and writes of them."""
