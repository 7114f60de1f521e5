-- The coordinators' shared task queue and survey state (FIREBIM__QUEUE__URL_FILE, queue-db-url): a database of
-- its own beside the portfolio's, owned by the same user. Run once, when the server's data folder is created.
CREATE DATABASE firebim_queue OWNER firebim;
