// Copy buttons beside ids: a button[data-copy] copies its value (hidden when scripts do not run).
(function () {
  "use strict";
  function fallback(text) {
    // navigator.clipboard needs a secure context (https or localhost); elsewhere select and copy.
    var area = document.createElement("textarea");
    area.value = text;
    area.setAttribute("readonly", "");
    area.style.position = "fixed";
    area.style.left = "-9999px";
    document.body.appendChild(area);
    area.select();
    var ok = false;
    try { ok = document.execCommand("copy"); } catch (e) { ok = false; }
    document.body.removeChild(area);
    return ok ? Promise.resolve() : Promise.reject(new Error("copy refused"));
  }
  function copy(text) {
    if (navigator.clipboard && window.isSecureContext) {
      return navigator.clipboard.writeText(text).catch(function () { return fallback(text); });
    }
    return fallback(text);
  }
  document.querySelectorAll("button.copy[data-copy]").forEach(function (button) {
    button.hidden = false;
    button.addEventListener("click", function () {
      copy(button.getAttribute("data-copy")).then(
        function () { button.textContent = "Copied"; button.setAttribute("data-copied", "true"); },
        function () { button.textContent = "Select and copy by hand"; }
      );
      setTimeout(function () { button.textContent = "Copy"; }, 2000);
    });
  });
})();
