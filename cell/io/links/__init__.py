"""The links between processes: jobs (:mod:`.jobs`), their shared-memory ring (:mod:`.jobqueue`) and WebSocket
link (:mod:`.joblink`); X-ray lines (:mod:`.lines`), their ring (:mod:`.linering`) and file (:mod:`.linefile`);
shared-memory segments (:mod:`.shm`); the status and command endpoint (:mod:`.endpoint`)."""
