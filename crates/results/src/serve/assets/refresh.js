// moldy serve: reloads the page when the results database changes (a run writing into it). The page itself is
// whole without this script; it only asks /api/version every few seconds and compares the token the page was
// drawn with.
(function () {
  "use strict";
  var drawn = document.body.getAttribute("data-version");
  if (drawn === null) {
    return;
  }
  function later(ms) {
    window.setTimeout(poll, ms);
  }
  function poll() {
    fetch("/api/version", { cache: "no-store" })
      .then(function (reply) {
        return reply.ok ? reply.json() : null;
      })
      .then(function (now) {
        if (now && now.version !== drawn) {
          window.location.reload();
        } else {
          later(2000);
        }
      })
      .catch(function () {
        // The server stopped or restarts: keep asking, less often.
        later(5000);
      });
  }
  later(2000);
})();
