"""The links between processes: jobs (:mod:`.jobs`), their shared-memory ring (:mod:`.jobqueue`) and WebSocket
link (:mod:`.joblink`); X-ray lines (:mod:`.lines`), their ring (:mod:`.linering`) and file (:mod:`.linefile`);
shared-memory segments (:mod:`.shm`); the status and command endpoint (:mod:`.endpoint`) and the typed status
snapshot it carries (:mod:`.status`); what they share: the threaded asyncio loop (:mod:`.loopthread`) and the
message checks (:mod:`.validate`)."""
