"""The operator page: static files (HTML, CSS, JavaScript modules) served by ``couchtrack
serve`` at ``/``. A package only so that the files install with the wheel."""
