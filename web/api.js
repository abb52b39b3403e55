// The panel's one way to the server (loaded before app.js and sweeps.js): the token the page was opened
// with (?token=), JSON requests that carry it, and the API's contracts (GET /api/meta: channel names, run
// statuses), read once. Plain script, no build: window.softpneuApi.
(function () {
  "use strict";
  const token = new URLSearchParams(location.search).get("token");

  // the token header of a mutating request (docs/api.md, "Security"); GET needs none but it does no harm
  function headers(json) {
    const h = {};
    if (json) h["Content-Type"] = "application/json";
    if (token) h["X-Softpneu-Token"] = token;
    return h;
  }

  // {ok, status, data}: data is the JSON body, or null when there is none
  async function request(method, path, body) {
    const r = await fetch(path, { method, headers: headers(body !== undefined),
      body: body === undefined ? undefined : JSON.stringify(body) });
    let data = null;
    try { data = await r.json(); } catch (e) { data = null; }
    return { ok: r.ok, status: r.status, data };
  }

  // the server's message of an error answer ({"detail": [{"msg": ...}]}), else the status
  function message(data, fallback) {
    return (data && Array.isArray(data.detail) && data.detail[0] && data.detail[0].msg) || fallback;
  }

  // a URL with the token as a query parameter (websockets and iframes cannot send headers)
  function withToken(url) {
    if (!token) return url;
    return url + (url.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(token);
  }

  let metaAnswer = null;
  // GET /api/meta once: {channels, statuses, final_statuses}
  function meta() {
    if (!metaAnswer) {
      metaAnswer = request("GET", "/api/meta").then((r) => {
        if (!r.ok) throw new Error("GET /api/meta: " + message(r.data, "HTTP " + r.status));
        return r.data;
      });
    }
    return metaAnswer;
  }

  window.softpneuApi = { token, headers, request, message, withToken, meta };
})();
