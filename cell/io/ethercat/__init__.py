"""The EtherCAT master side: the bus protocol (:mod:`.bus`) and its SOEM backend (:mod:`.soem`), the slaves'
process images and the configured chain (:mod:`.slaves`), CiA 402 (:mod:`.cia402`, pure) and the drive handle
(:mod:`.drive`), bring-up over SDO (:mod:`.bringup`), and bus recovery off the cycle (:mod:`.supervisor`). The
in-process sibling, :mod:`cell.io.ethercat.fake`, runs the slave models the emulator also runs.
"""
