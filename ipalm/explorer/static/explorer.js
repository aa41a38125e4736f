// Draw every plot of the page with the vendored vega-embed (SVG, so the figures are text-searchable).
// `ast: true` evaluates Vega's expressions with vega-embed's interpreter instead of compiling
// them with Function, so the pages' Content-Security-Policy needs no 'unsafe-eval'.
(function () {
  "use strict";
  document.querySelectorAll("div.vega[data-spec]").forEach(function (el) {
    var source = document.getElementById(el.getAttribute("data-spec"));
    if (!source || typeof vegaEmbed !== "function") { return; }
    var spec = JSON.parse(source.textContent);
    vegaEmbed(el, spec, { renderer: "svg", actions: false, tooltip: true, ast: true })
      .then(function (result) {
        el.setAttribute("data-rendered", "true");
        var svg = el.querySelector("svg");
        if (svg) { svg.setAttribute("aria-hidden", "true"); }
      })
      .catch(function (err) {
        el.setAttribute("data-error", String(err));
        el.textContent = "The plot could not be drawn: " + err;
      });
  });
})();
